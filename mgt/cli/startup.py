"""Start-up machinery of an ``mgt`` command's own process: opt-in, version-guarded, plain on any doubt.

Only the entry point turns it on (``mgt.cli.main.main`` called as the program: the ``mgt`` script, ``python -m
mgt.cli``), by ``activate()`` before anything imports torch; importing ``mgt`` (or this module) as a library changes
nothing. Three tricks, each verified on the torch versions in ``VERIFIED_TORCH`` only (``torch_version()`` reads the
installed one without importing torch); on any other version, with ``MGT_LEAN_STARTUP=0``, where torch is already
imported, or on any error while switching on, ``activate()`` returns False and the process starts plainly:

- **Lean torch import.** ``import torch`` spends about a third of its ~1.3 s in ``torch._meta_registrations``
  (meta kernels and decompositions for ``torch.compile`` / ``torch.export`` / meta tensors) and ``torch.export``,
  which inference never uses. While torch's own ``__init__`` runs, the two names (``DEFERRED``) resolve to stand-in
  modules, taken out of ``sys.modules`` as soon as torch is imported: a later ``import torch.export`` (or an
  attribute of a stand-in, e.g. ``torch.export.export``) loads the real module, registrations included. The first
  import of the compiler stack (``TRIGGERS``: ``torch.optim`` imports ``torch._dynamo`` on first use) loads both
  first, in torch's own order (else a circular import inside ``torch._prims``). This relies on torch's private
  import order: hence the version guard.
- **roma without the compiler.** roma's ``mappings`` wraps two autograd functions in ``torch._dynamo.disable`` at
  import time, which imports the whole compiler stack (~1.3 s, half of a photo-only ``mgt reconstruct``'s start-up).
  The wrapper only acts under ``torch.compile``, which the project never uses: while roma is imported (whoever
  imports it first: Anny, the body model, the fit), ``torch._dynamo`` is a stand-in whose ``disable`` returns the
  function unchanged; it is removed afterwards (a later ``import torch._dynamo`` gets the real one). Where the
  compiler is already loaded roma is imported as usual; where the stand-in does not suffice for the installed roma
  (its import raises), the partial import is forgotten and roma imported for real.
- **Quick exit** (``exit_now``): a short command ends without the interpreter's teardown of torch and every module
  (~0.3 s). ``activate()`` registers ``_end_process`` with ``atexit`` before the command imports its libraries, so
  the interpreter runs it last: after joining the non-daemon threads (``threading``'s own shutdown, executors
  included) and after every atexit handler registered later (multiprocessing's children and finalizers,
  ``weakref.finalize``, e.g. temporary folders); it then runs ``logging.shutdown()`` (its handler was registered
  when ``mgt.cli.main`` imported ``logging``, before this one: the only earlier one), flushes the standard streams
  and ends the process with ``os._exit``. Unarmed (every other command, an inactive start-up) it does nothing:
  ``exit_now`` is then a plain ``SystemExit``.

A hook that cannot find or wrap its module leaves it to the plain import. An error inside torch's own import under
the stand-ins is raised as it is (torch's C extension registers its operators once: ``__init__`` cannot run twice in
a process), which is what the version guard is for.

The forked photo child (``mgt.inference.forked``) inherits the hooks: its own first ``import torch`` is the lean one.
"""

from __future__ import annotations

import atexit
import importlib
import importlib.util
import os
import re
import sys
import types

VERIFIED_TORCH = ("2.13",)  # torch release series (major.minor) the tricks were verified on
ENV = "MGT_LEAN_STARTUP"  # "0": a plain start-up even where the tricks would apply

_active = False
_exit_code: int | None = None  # set by exit_now: _end_process ends the process with it
_registered = False  # _end_process registered with atexit (once per process)


def torch_version() -> str | None:
    """The installed torch's ``__version__``, without importing torch: its ``torch/version.py`` read as text (what
    ``torch.__version__`` is made of; ``importlib.metadata`` would add 20-60 ms); None where not found."""
    spec = importlib.util.find_spec("torch")
    for folder in (spec.submodule_search_locations or ()) if spec is not None else ():
        try:
            with open(os.path.join(folder, "version.py"), encoding="utf-8") as f:
                found = re.search(r"""^__version__\s*=\s*['"]([^'"]+)['"]""", f.read(), re.MULTILINE)
        except OSError:
            continue
        if found:
            return found.group(1)
    return None


def verified(version: str | None) -> bool:
    """Whether the tricks were verified on torch ``version`` (its release series in ``VERIFIED_TORCH``)."""
    if not version:
        return False
    release = re.match(r"(\d+)\.(\d+)", version)
    return release is not None and f"{release.group(1)}.{release.group(2)}" in VERIFIED_TORCH


def activate() -> bool:
    """Switch the start-up machinery on in this process (idempotent); whether it is on. Off (False, nothing
    changed) with ``MGT_LEAN_STARTUP=0``, where torch is imported already, on a torch version not verified, or on
    any error."""
    global _active, _registered
    if _active:
        return True
    try:
        if os.environ.get(ENV, "1") == "0" or "torch" in sys.modules or not verified(torch_version()):
            return False
        if not _registered:
            atexit.register(_end_process)
            _registered = True
        for finder in (_ROMA, _TORCH):
            if finder not in sys.meta_path:
                sys.meta_path.insert(0, finder)
        _active = True
    except Exception:  # noqa: BLE001 - whatever went wrong: the plain start-up
        deactivate()
        return False
    return True


def deactivate() -> None:
    """Switch it off: the coming imports of torch and roma are the plain ones, ``exit_now`` the plain exit. (What
    was imported under a stand-in stays; the real modules load on their first use as ever.)"""
    global _active, _exit_code
    for finder in (_TORCH, _ROMA):
        if finder in sys.meta_path:
            sys.meta_path.remove(finder)
    _active, _exit_code = False, None


def active() -> bool:
    """Whether the machinery is on in this process."""
    return _active


# --- the lean torch import -------------------------------------------------------------------------------------
# (the finders and the loader are duck-typed, as the import system takes them: importlib.abc would import
# importlib.resources and with it tempfile and typing first thing; importing mgt.cli and switching this on: 13 ms
# against 22 ms for mgt.cli and the former mgt.cli.lean_torch, medians of 15 alternating fresh processes)

DEFERRED = ("torch._meta_registrations", "torch.export")

# the compiler stack (``torch.optim`` imports ``torch._dynamo`` on first use): its modules expect the deferred ones,
# imported first as in torch's own order, else they hit a circular import between torch._prims and its helpers
TRIGGERS = ("torch._dynamo", "torch._inductor", "torch._subclasses", "torch._export", "torch._prims", "torch._refs",
            "torch._decomp", "torch._functorch.aot_autograd", "torch.fx.experimental.proxy_tensor",
            "torch.utils._content_store", "torch.onnx")


class _StandIn(types.ModuleType):
    """A deferred module: the first attribute read imports the real one (once the stand-in left sys.modules)."""

    def __getattr__(self, name: str):
        if name.startswith("__") and name.endswith("__"):  # introspection (copy, pickle, help): not a reason to load
            raise AttributeError(name)
        if sys.modules.get(self.__name__) is self:  # still inside torch's own import
            raise AttributeError(f"{self.__name__} is deferred while torch imports ({name})")
        return getattr(importlib.import_module(self.__name__), name)


class _Loader:
    """After torch's import: the first import of the compiler stack loads the deferred modules first."""

    def find_spec(self, fullname, path, target=None):
        if fullname not in TRIGGERS:
            return None
        load_deferred()
        module = sys.modules.get(fullname)
        if module is None:  # not among what the deferred modules import: the normal finders load it
            return None
        # loaded just now by the deferred modules (torch._prims, torch._refs, ...): the import machinery, which had
        # not found it, must take that module instead of executing it a second time. It would swap a returned spec
        # for the module's own (and execute that), so the module's spec is set aside until _Loaded puts it back
        loaded = _Loaded(module, module.__spec__)
        module.__spec__ = None
        return importlib.util.spec_from_loader(fullname, loaded)


class _Loaded:
    """A loader that hands back an already executed module and puts its own spec back on it."""

    def __init__(self, module, spec):
        self.module, self.spec = module, spec

    def create_module(self, spec):
        return self.module

    def exec_module(self, module):
        if self.spec is not None:
            module.__spec__ = self.spec
            module.__loader__ = self.spec.loader


def load_deferred() -> None:
    """Import the deferred modules now (in torch's order) and stop watching; idempotent."""
    if _LOADER in sys.meta_path:
        sys.meta_path.remove(_LOADER)
    for name in DEFERRED:
        importlib.import_module(name)


_LOADER = _Loader()


def _wrapped_spec(finder, name: str, wrap):
    """``name``'s spec as the normal finders find it (``finder`` leaves ``sys.meta_path`` first: one use), its
    module executed by ``wrap(run, module)``; None (the normal finders' turn: a plain import) where that fails or
    its loader does not execute modules."""
    if finder in sys.meta_path:
        sys.meta_path.remove(finder)
    try:
        spec = importlib.util.find_spec(name)
        run = spec.loader.exec_module
        spec.loader.exec_module = lambda module: wrap(run, module)
    except Exception:  # noqa: BLE001 - not found, no exec_module, a read-only loader...: the plain import
        return None
    return spec


def _lean_torch(run, module) -> None:
    stand_ins = {name: _StandIn(name) for name in DEFERRED if name not in sys.modules}
    sys.modules.update(stand_ins)
    try:
        run(module)
    finally:
        for name, mod in stand_ins.items():
            if sys.modules.get(name) is mod:
                del sys.modules[name]
    sys.meta_path.insert(0, _LOADER)


class _TorchFinder:
    """Finds ``torch`` once, as the normal finders do, and runs its ``__init__`` with the stand-ins."""

    def find_spec(self, fullname, path, target=None):
        return _wrapped_spec(self, "torch", _lean_torch) if fullname == "torch" else None


_TORCH = _TorchFinder()


# --- roma without the compiler -----------------------------------------------------------------------------------

def _roma_without_dynamo(run, module) -> None:
    import torch  # roma's own first import (the lean one where that hook is still waiting)

    if "torch._dynamo" in sys.modules:  # the compiler is loaded already: nothing to save
        run(module)
        return
    stand_in = types.ModuleType("torch._dynamo")
    stand_in.disable = lambda fn=None, recursive=True, **_: fn
    sys.modules["torch._dynamo"] = stand_in
    initial = dict(module.__dict__)  # as the import machinery made it, before roma's code ran
    try:
        run(module)
        return
    except Exception:  # noqa: BLE001 - a roma that needs more of the compiler: forget the partial import
        for name in [n for n in sys.modules if n.startswith("roma.")]:
            del sys.modules[name]
        module.__dict__.clear()  # its submodules bound as attributes too: each is executed again
        module.__dict__.update(initial)
    finally:
        if sys.modules.get("torch._dynamo") is stand_in:
            del sys.modules["torch._dynamo"]
        if torch.__dict__.get("_dynamo") is stand_in:
            del torch.__dict__["_dynamo"]
    run(module)  # imported for real


class _RomaFinder:
    """Finds ``roma`` once, as the normal finders do, and runs its import with the ``torch._dynamo`` stand-in."""

    def find_spec(self, fullname, path, target=None):
        return _wrapped_spec(self, "roma", _roma_without_dynamo) if fullname == "roma" else None


_ROMA = _RomaFinder()


# --- the quick exit ----------------------------------------------------------------------------------------------

def exit_now(code: int) -> None:
    """End the process with ``code`` (raises ``SystemExit``). Where the machinery is on, without the interpreter's
    teardown of every module: after the non-daemon threads and the atexit handlers, ``_end_process`` ends it."""
    global _exit_code
    code = int(code or 0)
    if _active and _registered:
        _exit_code = code
    raise SystemExit(code)


def _end_process() -> None:
    """The last atexit handler (registered before the command's libraries): once ``exit_now`` armed it, end the
    process here; logging's handler, registered before it, is run here."""
    if _exit_code is None:
        return
    try:
        if "logging" in sys.modules:
            sys.modules["logging"].shutdown()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except (OSError, ValueError):  # a closed or broken pipe: nothing more to say
                pass
        os._exit(_exit_code)


__all__ = ["DEFERRED", "ENV", "TRIGGERS", "VERIFIED_TORCH", "activate", "active", "deactivate", "exit_now",
           "load_deferred", "torch_version", "verified"]

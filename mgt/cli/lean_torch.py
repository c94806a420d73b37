"""Start-up of ``mgt`` commands: torch imported without the two modules only its compiler and exporter use.

``import torch`` spends about a third of its ~1.3 s in ``torch._meta_registrations`` (Python meta kernels and
decompositions for meta / fake tensors: ``torch.compile``, ``torch.export``) and ``torch.export``. Inference
never compiles, exports or makes meta tensors (nothing in the project does), so ``install()`` defers both:
while torch's own ``__init__`` runs, the two names resolve to stand-in modules, which are taken out of
``sys.modules`` as soon as torch is imported. A later ``import torch.export`` / ``import torch._meta_registrations``
(or an attribute of a stand-in, e.g. ``torch.export.export``) then loads the real module, registrations included:
deferred, not removed; the first import of the compiler stack (``TRIGGERS``: ``torch.optim`` imports
``torch._dynamo`` when it is first used) loads both first, in torch's own order.

Only the ``mgt`` entry point calls ``install()`` (a library user's process is left as it is), and only before torch
is imported; it hooks the first ``import torch`` wherever that happens (the forked photo child included).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types

DEFERRED = ("torch._meta_registrations", "torch.export")


class _StandIn(types.ModuleType):
    """A deferred module: the first attribute read imports the real one (once the stand-in left sys.modules)."""

    def __getattr__(self, name: str):
        if name.startswith("__") and name.endswith("__"):  # introspection (copy, pickle, help): not a reason to load
            raise AttributeError(name)
        if sys.modules.get(self.__name__) is self:  # still inside torch's own import
            raise AttributeError(f"{self.__name__} is deferred while torch imports ({name})")
        return getattr(importlib.import_module(self.__name__), name)


# the compiler stack (``torch.optim`` imports ``torch._dynamo`` on first use): its modules expect the deferred ones,
# imported first as in torch's own order, else they hit a circular import between torch._prims and its helpers
TRIGGERS = ("torch._dynamo", "torch._inductor", "torch._subclasses", "torch._export", "torch._prims", "torch._refs",
            "torch._decomp", "torch._functorch.aot_autograd", "torch.fx.experimental.proxy_tensor",
            "torch.utils._content_store", "torch.onnx")


class _Loader(importlib.abc.MetaPathFinder):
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


class _Loaded(importlib.abc.Loader):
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


class _TorchFinder(importlib.abc.MetaPathFinder):
    """Finds ``torch`` once, as the normal finders do, and wraps its module execution with the stand-ins."""

    def find_spec(self, fullname, path, target=None):
        if fullname != "torch":
            return None
        uninstall()
        spec = importlib.util.find_spec("torch")
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            stand_ins = {name: _StandIn(name) for name in DEFERRED if name not in sys.modules}
            sys.modules.update(stand_ins)
            try:
                run(module)
            finally:
                for name, mod in stand_ins.items():
                    if sys.modules.get(name) is mod:
                        del sys.modules[name]
            sys.meta_path.insert(0, _LOADER)

        spec.loader.exec_module = exec_module
        return spec


_FINDER = _TorchFinder()


def install() -> bool:
    """Defer the two modules in this process's coming ``import torch``; False when torch is already imported."""
    if "torch" in sys.modules:
        return False
    if _FINDER not in sys.meta_path:
        sys.meta_path.insert(0, _FINDER)
    return True


def uninstall() -> None:
    """Remove the hook (torch's next import, if any, is the plain one)."""
    if _FINDER in sys.meta_path:
        sys.meta_path.remove(_FINDER)


__all__ = ["DEFERRED", "install", "uninstall"]

"""mgt.cli.startup: a command's start-up machinery (lean torch import, roma without the compiler, quick exit) is
opt-in, guarded by the torch version and plain otherwise; each check runs in a fresh process."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mgt.cli import startup

_ON = "import sys\nfrom mgt.cli import startup\nassert startup.activate()\n"


def _python(code: str, timeout: int = 120, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env)


def _ok(code: str, timeout: int = 120) -> str:
    res = _python(code, timeout)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout.strip()


@pytest.mark.parametrize("version, ok", [("2.13.0+cpu", True), ("2.13.1", True), ("2.13.0a0+git1234", True),
                                         ("2.12.1", False), ("2.14.0", False), ("3.13.0", False), ("", False),
                                         (None, False), ("nightly", False)])
def test_only_the_verified_torch_versions(version, ok):
    assert startup.verified(version) is ok


def test_the_version_is_read_without_importing_torch():
    import torch

    assert startup.torch_version() == str(torch.__version__)
    assert _ok("import sys\nfrom mgt.cli import startup\nv = startup.torch_version()\nprint(bool(v), 'torch' in "
               "sys.modules)") == "True False"


_LEAN = _ON + """
import torch
deferred = [n for n in startup.DEFERRED if n in sys.modules]
x = torch.linspace(0, 1, 5, dtype=torch.float64, requires_grad=True)
(torch.sin(x) ** 2).sum().backward()
assert torch.allclose(x.grad, torch.sin(2 * x))
import torch.nn.functional as F
g = F.grid_sample(torch.ones(1, 1, 4, 4), torch.zeros(1, 1, 1, 2), align_corners=True)
assert float(g) == 1.0
assert torch.empty(2, 3, device="meta").shape == (2, 3)
name = torch.export.export.__name__  # an attribute of a stand-in loads the real module
import torch._meta_registrations
loaded = [n for n in startup.DEFERRED if n in sys.modules]
print(deferred, name, loaded, type(sys.modules["torch.export"]).__name__, startup.active())
"""


def test_torch_imports_without_the_deferred_modules_and_loads_them_when_asked():
    assert _ok(_LEAN) == "[] export ['torch._meta_registrations', 'torch.export'] module True"


def test_the_compiler_stack_loads_them_first():
    """torch.optim imports torch._dynamo on first use, whose modules need the deferred ones imported first (else a
    circular import inside torch._prims): the first such import loads them, and an Adam step runs."""
    code = _ON + ("import torch\nbefore = [n for n in startup.DEFERRED if n in sys.modules]\n"
                  "w = torch.nn.Parameter(torch.ones(3))\nopt = torch.optim.Adam([w], lr=0.1)\n"
                  "(w ** 2).sum().backward()\nopt.step()\n"
                  "print(before, [n for n in startup.DEFERRED if n in sys.modules], bool((w < 1).all()))\n")
    assert _ok(code) == "[] ['torch._meta_registrations', 'torch.export'] True"


def test_compiler_modules_imported_first_in_any_order_load_once():
    """A trigger that the deferred modules import themselves (torch._prims, torch._refs) is not executed twice (a
    second execution registers its operators again and fails), and torch.func's transforms work."""
    for first in ("torch._prims", "torch._refs", "torch._decomp", "torch._dynamo"):
        code = _ON + (f"import torch\nimport {first}\nmod = sys.modules['{first}']\nimport {first} as again\n"
                      "assert again is mod\nx = torch.tensor([1.0, 2.0], dtype=torch.float64)\n"
                      "j = torch.func.jacrev(lambda v: (v ** 3).sum())(x)\nassert torch.allclose(j, 3 * x ** 2)\n"
                      "print('ok', mod.__spec__.name)\n")
        assert _ok(code) == f"ok {first}", first


def test_roma_imports_without_the_compiler_which_a_later_import_loads_for_real():
    code = _ON + """
import roma, torch
assert "torch._dynamo" not in sys.modules and "_dynamo" not in torch.__dict__
R = roma.rotvec_to_rotmat(torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64))
M = R + 0.01 * torch.randn(1, 3, 3, dtype=torch.float64)
P = roma.special_procrustes(M.requires_grad_())
P.sum().backward()
assert torch.allclose(P, R, atol=0.05) and torch.isfinite(M.grad).all()
assert torch.allclose(roma.rotmat_to_rotvec(R), torch.tensor([[0.0, 0.0, 0.5]], dtype=torch.float64))
import torch._dynamo
real = sys.modules["torch._dynamo"]
print(real is torch._dynamo, bool(getattr(real, "__file__", None)), hasattr(real, "optimize"),
      [n for n in startup.DEFERRED if n in sys.modules])
"""
    assert _ok(code) == "True True True ['torch._meta_registrations', 'torch.export']"


def test_a_command_process_never_loads_the_compiler_stack():
    """Building the body model, posing, the network and the fit in a command's process: neither the deferred
    modules nor torch._dynamo (roma's import would) are imported."""
    code = _ON + ("from mgt.body import get_body_model\nfrom mgt.inference.api import Reconstructor\n"
                  "from mgt.fitting.fit import fit_body\nimport mgt.fitting.image_fit\n"
                  "body = get_body_model('anny')\nv = body.pose_all_vertices(body.default_params(1))\n"
                  "r = Reconstructor.from_pretrained()\nimport roma\n"
                  "print([n for n in (*startup.DEFERRED, 'torch._dynamo') if n in sys.modules], 'roma' in sys.modules)")
    assert _ok(code, timeout=300) == "[] True"


_STAND_INS = """
import sys
from mgt.cli import startup
print(startup.active(), [f for f in sys.meta_path if type(f).__module__ == "mgt.cli.startup"],
      [n for n, m in sys.modules.items() if type(m).__name__ == "_StandIn"
       or (n in (*startup.DEFERRED, "torch._dynamo") and not getattr(m, "__file__", None))])
"""


def test_the_library_path_installs_nothing():
    """``import mgt.body; get_body_model("anny")`` without the CLI: plain imports (torch, roma and, through roma,
    the real torch._dynamo), no hook, no stand-in; not even the start-up module is imported."""
    code = ("import sys\nimport mgt.body\nfrom mgt.body import get_body_model\nbody = get_body_model('anny')\n"
            "v = body.pose_all_vertices(body.default_params(1))\n"
            "print('mgt.cli.startup' in sys.modules, 'roma' in sys.modules,\n"
            "      bool(sys.modules['torch._dynamo'].__file__))\n" + _STAND_INS)
    assert _ok(code, timeout=300).splitlines() == ["False True True", "False [] []"]


@pytest.mark.parametrize("how", ["version", "env", "error", "torch first"])
def test_elsewhere_a_plain_start_up(how):
    """Another torch version, ``MGT_LEAN_STARTUP=0``, an error while switching on, or torch imported already:
    ``activate()`` is False, nothing is installed and torch, roma and torch._dynamo are the plain imports."""
    pre = {"version": "startup.torch_version = lambda: '2.14.0'\n",
           "env": "import os\nos.environ['MGT_LEAN_STARTUP'] = '0'\n",
           "error": "startup.torch_version = lambda: 1 / 0\n",
           "torch first": "import torch\n"}[how]
    code = ("import sys\nfrom mgt.cli import startup\n" + pre + "print(startup.activate())\nimport torch, roma\n"
            "print([n for n in (*startup.DEFERRED, 'torch._dynamo') if n not in sys.modules])\n" + _STAND_INS)
    assert _ok(code).splitlines() == ["False", "[]", "False [] []"]


_EXIT = """
import atexit, logging, sys, threading, time
from mgt.cli import startup
print("on", startup.activate())
import torch
class Teardown:
    def __del__(self):
        print("teardown", flush=True)
kept = Teardown()  # collected by the interpreter's teardown only
logging.basicConfig(filename=sys.argv[1], level=logging.INFO)
logging.getLogger("x").info("logged")
atexit.register(lambda: print("atexit handler"))
threading.Thread(target=lambda: (time.sleep(0.3), print("thread done"))).start()
print("buffered, not flushed")
startup.exit_now(3)
print("not reached")
"""


@pytest.mark.parametrize("on", [True, False])
def test_exit_now(tmp_path, on):
    """Armed, the process ends after its non-daemon threads, the atexit handlers, logging's shutdown and the
    flushing of its streams, without the interpreter's teardown; unarmed (another torch version) it is the plain
    exit: the same output and code, the teardown included."""
    code = _EXIT if on else _EXIT.replace("print(\"on\", startup.activate())",
                                          "startup.torch_version = lambda: '2.99.0'\nprint('on', startup.activate())")
    log = tmp_path / "log.txt"
    res = subprocess.run([sys.executable, "-c", code, str(log)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 3, res.stderr[-2000:]
    lines = res.stdout.splitlines()
    assert lines[:4] == [f"on {on}", "buffered, not flushed", "thread done", "atexit handler"], res.stdout
    assert ("teardown" in lines) is not on and "not reached" not in lines
    assert "logged" in log.read_text()


def test_the_entry_point_switches_it_on_and_a_library_call_does_not(monkeypatch):
    """``main()`` as the program activates the machinery (a fresh process: the lean torch import follows),
    ``main(argv)`` called from Python does not."""
    code = ("import sys\nsys.argv = ['mgt', 'fit-body', '--help']\nfrom mgt.cli import main, startup\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\nprint(startup.active())\nimport torch\n"
            "print([n for n in startup.DEFERRED if n in sys.modules])\n")
    res = _python(code)
    assert res.returncode == 0 and res.stdout.strip().splitlines()[-2:] == ["True", "[]"], res.stderr[-2000:]
    calls = []
    monkeypatch.setattr(startup, "activate", lambda: calls.append(1))
    from mgt.cli import main

    with pytest.raises(SystemExit):
        main(["fit-body", "--help"])
    assert calls == []


def test_a_roma_that_needs_more_of_the_compiler_is_imported_for_real(tmp_path):
    """Where the stand-in does not suffice (the import raises under it), the partial import is forgotten and roma
    imported again with the real torch._dynamo."""
    (tmp_path / "roma").mkdir()
    (tmp_path / "roma" / "__init__.py").write_text("import torch\nfrom roma import part\n"
                                                   "COMPILING = torch._dynamo.is_compiling()\n")
    (tmp_path / "roma" / "part.py").write_text("import torch\nDISABLED = torch._dynamo.disable(abs)\n")
    code = _ON + ("import roma, torch\nprint(roma.COMPILING, roma.part.DISABLED is abs, sys.modules['roma.part'] is "
                  "roma.part, bool(sys.modules['torch._dynamo'].__file__), 'torch._meta_registrations' in sys.modules)")
    import os

    res = _python(code, env={**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])})
    assert res.returncode == 0 and res.stdout.strip() == "False False True True True", res.stderr[-2000:]

"""mgt.cli.lean_torch: a command's torch import defers the compiler-only modules, which still load when asked for."""

from __future__ import annotations

import subprocess
import sys

_CODE = """
import sys
from mgt.cli import lean_torch
assert lean_torch.install()
import torch
deferred = [n for n in lean_torch.DEFERRED if n in sys.modules]
x = torch.linspace(0, 1, 5, dtype=torch.float64, requires_grad=True)
(torch.sin(x) ** 2).sum().backward()
assert torch.allclose(x.grad, torch.sin(2 * x))
import torch.nn.functional as F
g = F.grid_sample(torch.ones(1, 1, 4, 4), torch.zeros(1, 1, 1, 2), align_corners=True)
assert float(g) == 1.0
assert torch.empty(2, 3, device="meta").shape == (2, 3)
name = torch.export.export.__name__  # an attribute of a stand-in loads the real module
import torch._meta_registrations
loaded = [n for n in lean_torch.DEFERRED if n in sys.modules]
print(deferred, name, loaded, type(sys.modules["torch.export"]).__name__, lean_torch.install())
"""


def test_torch_imports_without_the_deferred_modules_and_loads_them_when_asked():
    out = subprocess.run([sys.executable, "-c", _CODE], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[] export ['torch._meta_registrations', 'torch.export'] module False", out.stderr


def test_the_compiler_stack_loads_them_first():
    """torch.optim imports torch._dynamo on first use, whose modules need the deferred ones imported first (else a
    circular import inside torch._prims): the first such import loads them, and training runs."""
    code = ("import sys\nfrom mgt.cli import lean_torch\nlean_torch.install()\nimport torch\n"
            "before = [n for n in lean_torch.DEFERRED if n in sys.modules]\n"
            "w = torch.nn.Parameter(torch.ones(3))\nopt = torch.optim.Adam([w], lr=0.1)\n"
            "(w ** 2).sum().backward()\nopt.step()\n"
            "print(before, [n for n in lean_torch.DEFERRED if n in sys.modules], bool((w < 1).all()))\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[] ['torch._meta_registrations', 'torch.export'] True"


def test_a_command_process_never_loads_them():
    code = ("import sys\nfrom mgt.cli import lean_torch\nlean_torch.install()\n"
            "from mgt.body import get_body_model\nfrom mgt.inference.api import Reconstructor\n"
            "from mgt.fitting.fit import fit_body\nimport mgt.fitting.image_fit\nr = Reconstructor.from_pretrained()\n"
            "print([n for n in lean_torch.DEFERRED if n in sys.modules])\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stderr


def test_compiler_modules_imported_first_in_any_order_load_once():
    """A trigger that the deferred modules import themselves (torch._prims, torch._refs) is not executed twice (a
    second execution registers its operators again and fails), and torch.func's transforms work."""
    for first in ("torch._prims", "torch._refs", "torch._decomp", "torch._dynamo"):
        code = ("import sys\nfrom mgt.cli import lean_torch\nlean_torch.install()\nimport torch\n"
                f"import {first}\nmod = sys.modules['{first}']\nimport {first} as again\nassert again is mod\n"
                "x = torch.tensor([1.0, 2.0], dtype=torch.float64)\n"
                "j = torch.func.jacrev(lambda v: (v ** 3).sum())(x)\nassert torch.allclose(j, 3 * x ** 2)\n"
                "print('ok', mod.__spec__.name)\n")
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0 and res.stdout.strip() == f"ok {first}", (first, res.stderr[-2000:])

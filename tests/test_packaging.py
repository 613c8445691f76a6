"""The wheel ships every subpackage and the model files."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for p in (ROOT / "vf_drake").rglob("__init__.py")
        if "__pycache__" not in p.parts
    }
    assert found <= listed, f"add {sorted(found - listed)} to [tool.setuptools] packages"
    assert "vf_drake._models" in listed
    data = {
        ".".join(("vf_drake._models",) + d.relative_to(ROOT / "models").parts)
        for d in (ROOT / "models").rglob("*")
        if d.is_dir() and "__pycache__" not in d.parts
    }
    assert data <= listed, f"add {sorted(data - listed)} to [tool.setuptools] packages (setuptools warns otherwise)"
    assert (ROOT / "models" / "package.xml").exists()

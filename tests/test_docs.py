"""The documentation builds: `mkdocs build --strict` passes, breaks on a broken reference, every
module has an API section, and every public name (`__all__`) carries its own docstring.

Docstrings are read from the source with `ast`, not with `inspect.getdoc`: `getdoc` would accept a
dataclass's generated `Name(field: type, ...)` text or a docstring inherited from `Enum` or
`Exception`. A method may inherit its docstring from the method it overrides in one of our
classes (the base states the contract).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import pkgutil
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("rccm_verify", "synthesis", "certify", "studies")
API_PAGES = ROOT / "docs" / "api"


def _module_names(package: str) -> list[str]:
    """The package and every module below it, `__main__` excluded (importing it runs the CLI)."""
    pkg = importlib.import_module(package)
    below = pkgutil.walk_packages(pkg.__path__, package + ".")
    return [package] + sorted(m.name for m in below if not m.name.endswith(".__main__"))


def _all_modules() -> list[str]:
    return [name for package in PACKAGES for name in _module_names(package)]


def _source_docstrings(path: Path) -> dict[str, bool]:
    """`qualname -> has its own docstring` for the functions and classes defined in `path`
    (module level and nested in classes); a property defined twice (getter, setter) counts as
    documented when either definition is."""
    found: dict[str, bool] = {}

    def visit(body: list[ast.stmt], prefix: str) -> None:
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + node.name
                found[name] = found.get(name, False) or ast.get_docstring(node) is not None
                if isinstance(node, ast.ClassDef):
                    visit(node.body, name + ".")

    visit(ast.parse(path.read_text(encoding="utf-8")).body, "")
    return found


def _ours(obj: Any, packages: tuple[str, ...]) -> bool:
    return getattr(obj, "__module__", "").split(".")[0] in packages


def _function_of(member: Any) -> Any:
    """The function behind a class attribute (method, static/class method, property), or None."""
    if isinstance(member, (staticmethod, classmethod)):
        return member.__func__
    if isinstance(member, property):
        return member.fget
    if inspect.isfunction(member):
        return member
    return None


class _Docstrings:
    """Own-docstring lookups by (module, qualname), one parse per module file."""

    def __init__(self) -> None:
        self._cache: dict[str, dict[str, bool]] = {}

    def has(self, obj: Any) -> bool:
        module = sys.modules[obj.__module__]
        if module.__name__ not in self._cache:
            self._cache[module.__name__] = _source_docstrings(Path(inspect.getfile(module)))
        known = self._cache[module.__name__]
        if obj.__qualname__ in known:
            return known[obj.__qualname__]
        return inspect.getdoc(obj) is not None  # made at run time (no def in the source)

    def method_has(self, cls: type, name: str, func: Any, packages: tuple[str, ...]) -> bool:
        if self.has(func):
            return True
        for base in cls.__mro__[1:]:
            inherited = _function_of(vars(base).get(name))
            if inherited is not None and _ours(inherited, packages) and self.has(inherited):
                return True
        return False


def _undocumented_public_names(module: ModuleType, docs: _Docstrings,
                                packages: tuple[str, ...] = PACKAGES) -> list[str]:
    """`module.name` (or `module.Class.method`) for each public name without a docstring."""
    missing = []
    for name in getattr(module, "__all__", ()):
        obj = inspect.unwrap(getattr(module, name))
        if not (inspect.isclass(obj) or inspect.isfunction(obj)) or not _ours(obj, packages):
            continue
        where = f"{obj.__module__}.{obj.__qualname__}"
        if not docs.has(obj):
            missing.append(where)
        if inspect.isclass(obj):
            for attr, member in vars(obj).items():
                func = _function_of(member)
                if attr.startswith("_") or func is None or not _ours(func, packages):
                    continue
                if not docs.method_has(obj, attr, func, packages):
                    missing.append(f"{where}.{attr}")
    return missing


def test_every_module_has_a_docstring() -> None:
    missing = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            if ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) is None:
                missing.append(path.relative_to(ROOT).as_posix())
    assert not missing, "modules without a module docstring:\n  " + "\n  ".join(missing)


def test_every_public_name_has_a_docstring() -> None:
    docs = _Docstrings()
    missing: set[str] = set()
    for name in _all_modules():
        missing.update(_undocumented_public_names(importlib.import_module(name), docs))
    assert not missing, "public names (in __all__) without a docstring:\n  " + "\n  ".join(
        sorted(missing))


PROBE = """\"\"\"A module made by the test.\"\"\"
import dataclasses

__all__ = ["bare", "told", "Base", "Child", "Plain", "Fields"]

def bare(): pass

def told():
    \"\"\"Told.\"\"\"

class Base:
    \"\"\"A base.\"\"\"
    def run(self):
        \"\"\"Run.\"\"\"
    def stop(self): pass
    def _hidden(self): pass

class Child(Base):
    \"\"\"A child: `run` inherits its docstring, `stop` has none to inherit.\"\"\"
    def run(self): pass
    def stop(self): pass

class Plain(Exception): pass

@dataclasses.dataclass
class Fields:
    x: int
"""


def test_docstring_check_names_each_missing_docstring(tmp_path: Path) -> None:
    """On a module written here: an undocumented function, method, exception and dataclass
    (`inspect.getdoc` would have accepted the last two), an override that inherits its text."""
    path = tmp_path / "docsprobe.py"
    path.write_text(PROBE, encoding="utf-8")
    spec = importlib.util.spec_from_file_location("docsprobe", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["docsprobe"] = module
    try:
        spec.loader.exec_module(module)
        got = _undocumented_public_names(module, _Docstrings(), packages=("docsprobe",))
    finally:
        del sys.modules["docsprobe"]
    assert sorted(got) == ["docsprobe.Base.stop", "docsprobe.Child.stop", "docsprobe.Fields",
                           "docsprobe.Plain", "docsprobe.bare"]


def _api_entries() -> dict[str, list[str]]:
    """`page stem -> modules named by its ::: blocks`."""
    return {page.stem: re.findall(r"^::: ([\w.]+)\s*$", page.read_text(encoding="utf-8"), re.M)
            for page in sorted(API_PAGES.glob("*.md"))}


def test_every_module_has_an_api_section_on_its_package_page() -> None:
    entries = _api_entries()
    assert set(entries) == set(PACKAGES), f"docs/api/ should hold one page per package: {entries}"
    for package in PACKAGES:
        expected, listed = _module_names(package), entries[package]
        assert len(listed) == len(set(listed)), f"docs/api/{package}.md lists a module twice"
        absent = sorted(set(expected) - set(listed))
        stale = sorted(set(listed) - set(expected))
        assert not absent, f"docs/api/{package}.md lacks `::: module` blocks for {absent}"
        assert not stale, f"docs/api/{package}.md names modules that do not exist: {stale}"


def _mkdocs_build(config_dir: Path, site: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=config_dir, capture_output=True, text=True, timeout=300)


def test_mkdocs_strict_build_passes(tmp_path: Path) -> None:
    proc = _mkdocs_build(ROOT, tmp_path / "site")
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    api = (tmp_path / "site" / "api" / "certify" / "index.html").read_text(encoding="utf-8")
    assert 'id="certify.pipeline.certify_checkpoint"' in api  # the reference was generated
    home = (tmp_path / "site" / "index.html").read_text(encoding="utf-8")
    assert "python -m pytest" in home  # the README is the home page


@pytest.fixture
def site_copy(tmp_path: Path) -> Path:
    """A copy of the documentation sources (the packages linked, not copied) to break."""
    copy = tmp_path / "repo"
    copy.mkdir()
    for name in ("mkdocs.yml", "README.md", "pyproject.toml"):
        shutil.copy(ROOT / name, copy / name)
    shutil.copytree(ROOT / "docs", copy / "docs")
    for package in PACKAGES:
        (copy / package).symlink_to(ROOT / package, target_is_directory=True)
    return copy


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text(encoding="utf-8") + text, encoding="utf-8")


@pytest.mark.slow  # one build each, about 2 s
@pytest.mark.parametrize(("page", "planted", "reported"), [
    ("docs/certificate.md", "\nSee [the schema](no-such-page.md).\n", "no-such-page.md"),
    ("docs/design.md", "\nSee [verdicts](certificate.md#no-such-heading).\n", "no-such-heading"),
    ("README.md", "\nSee [the guide](docs/no-such-guide.md).\n", "no-such-guide.md"),
    ("docs/api/certify.md", "\n::: certify.no_such_module\n", "certify.no_such_module"),
])
def test_mkdocs_strict_build_fails_on_a_broken_reference(
        site_copy: Path, tmp_path: Path, page: str, planted: str, reported: str) -> None:
    _append(site_copy / page, planted)
    proc = _mkdocs_build(site_copy, tmp_path / "site")
    output = proc.stdout + proc.stderr
    assert proc.returncode != 0, f"a broken reference in {page} built:\n{output}"
    assert reported in output


@pytest.mark.slow
def test_readme_links_into_docs_and_the_repository_build(site_copy: Path, tmp_path: Path) -> None:
    _append(site_copy / "README.md",
            "\nSee [the certificate](docs/certificate.md) and [the build](pyproject.toml).\n")
    proc = _mkdocs_build(site_copy, tmp_path / "site")
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}"
    home = (tmp_path / "site" / "index.html").read_text(encoding="utf-8")
    assert 'href="certificate/"' in home
    assert "the build (<code>pyproject.toml</code>)" in home


def _readme_hook() -> ModuleType:
    spec = importlib.util.spec_from_file_location("readme_hook", ROOT / "docs/hooks/readme.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_hook_rewrites_links_outside_code_only() -> None:
    rewrite = _readme_hook().rewrite_links
    text = ("[design](docs/design.md#units), ![fig](docs/api/certify.md), "
            "[build](pyproject.toml), [gone](docs/gone.md), [web](https://example.org/a.md), "
            "[top](#install), `[code](docs/design.md)`\n"
            "```\n[fenced](docs/design.md)\n```\n")
    assert rewrite(text, ROOT) == (
        "[design](design.md#units), ![fig](api/certify.md), "
        "build (`pyproject.toml`), [gone](docs/gone.md), [web](https://example.org/a.md), "
        "[top](#install), `[code](docs/design.md)`\n"
        "```\n[fenced](docs/design.md)\n```\n")

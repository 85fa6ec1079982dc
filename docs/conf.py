"""Sphinx configuration of the dynshape documentation.

Build (as ``.ci/run`` does, warnings are errors)::

    python -m sphinx -W --keep-going -b html docs /tmp/dynshape-docs

The API reference (``api.rst``) is generated from the docstrings by autosummary over the whole
``dynshape`` package (``:recursive:``), so a module that is added, renamed or moved needs no edit
here.
"""

from __future__ import annotations

import importlib
import pkgutil
import shutil
import sys
import types
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
# The generated module pages are rebuilt every time, so that a renamed or removed module leaves no
# stale page behind.
shutil.rmtree(HERE / "_api", ignore_errors=True)

# ``python -m dynshape`` runs the command line when imported; autosummary imports every module to
# list it, so give it an empty stand-in (names starting with "_" are not documented anyway).
sys.modules.setdefault("dynshape.__main__", types.ModuleType("dynshape.__main__"))

import dynshape  # noqa: E402
from dynshape.task.options import PLANNER_OPTIONS  # noqa: E402

project = "dynshape"
author = "the dynshape authors"
copyright = "the dynshape authors"
release = version = dynshape.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_generated", "Thumbs.db", ".DS_Store"]
templates_path = ["_templates"]

# MyST: headings get anchors so that pages can link to sections (and GitHub renders the same files).
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]

# autodoc / autosummary: one page per module, each object documented once, where it is defined.
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "show-inheritance": True}
# Optional extras that CI does not install with .[test,docs]: a module importing one still documents.
autodoc_mock_imports = ["mujoco", "example_robot_data"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented_params"
autodoc_preserve_defaults = True
# Only dynshape's own docstrings (an override of a standard-library method without one is left out).
autodoc_inherit_docstrings = False

napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True

html_theme = "alabaster"
html_static_path: list[str] = []
html_title = f"dynshape {release}"


def _reexports() -> dict[str, list[str]]:
    """For every package: the names its ``__all__`` imports from elsewhere, as their canonical paths.

    Package pages list them with links to where they are documented (once, in the defining
    module), so a renamed module changes the links, not these pages.
    """
    out: dict[str, list[str]] = {}
    packages = [dynshape] + [importlib.import_module(m.name) for m in
                             pkgutil.walk_packages(dynshape.__path__, "dynshape.") if m.ispkg]
    for pkg in packages:
        names = []
        for name in getattr(pkg, "__all__", ()):
            obj = getattr(pkg, name, None)
            home = getattr(obj, "__module__", None)
            if home and home != pkg.__name__ and hasattr(obj, "__qualname__"):
                names.append(f"{home}.{obj.__qualname__}")
        if names:
            out[pkg.__name__] = names
    return out


autosummary_context = {"reexports": _reexports()}


def _planner_options_tables() -> str:
    """One Markdown table per planner from the registry (``docs/guide/problem-files.md`` includes it)."""
    out = []
    for planner, options in PLANNER_OPTIONS.items():
        out += [f"#### `[planner.{planner}]`", "", "| option | default | kind | meaning |", "|---|---|---|---|"]
        for key, opt in options.items():
            kind = opt.kind + (f" ({', '.join(repr(c) for c in opt.choices)})" if opt.choices else "")
            default = "derived" if opt.default is None else f"`{opt.default!r}`"
            doc = opt.doc.replace("|", "\\|")
            out.append(f"| `{key}` | {default} | {kind} | {doc} |")
        out.append("")
    return "\n".join(out)


(HERE / "_generated").mkdir(exist_ok=True)
(HERE / "_generated" / "planner_options.md").write_text(_planner_options_tables(), encoding="utf-8")


def _canonical(target: str) -> str | None:
    """``dynshape.plan`` -> ``dynshape.evaluate.planning.plan``: where a re-exported name is documented."""
    parts = target.split(".")
    for i in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        home, qual = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
        name = f"{home}.{qual}" if home and qual else None
        return name if name != target else None
    return None


def _link_reexported(app, env, node, contnode):
    """Resolve a reference to a public name by its package (``:func:`dynshape.plan```)."""
    target = node.get("reftarget", "")
    if node.get("refdomain") != "py" or not target.startswith("dynshape."):
        return None
    canonical = _canonical(target)
    if canonical is None:
        return None
    node["reftarget"] = canonical
    return env.get_domain("py").resolve_xref(env, node["refdoc"], app.builder, node["reftype"], canonical,
                                             node, contnode)


def _nearest(modname: str | None, name: str, matches: list) -> list:
    """Of several objects a short name (``Run``, ``.refine``) may mean, the one its author meant.

    First the object that name is bound to in the referring module (what the code itself uses),
    else the one nearest the referring module in the package tree (a sibling before a cousin);
    all of them when that does not single one out (Sphinx then warns, and the build fails).
    """
    if not modname:
        return matches
    module = sys.modules.get(modname)
    bound = getattr(module, name.lstrip(".").split(".")[0], None) if module is not None else None
    if bound is not None:
        home = bound.__name__ if isinstance(bound, types.ModuleType) else _canonical(f"{modname}.{name.lstrip('.')}")
        chosen = [m for m in matches if m[0] == home]
        if len(chosen) == 1:
            return chosen
    here = modname.split(".")

    def nearness(match) -> tuple[int, int]:
        there = match[0].split(".")
        shared = next((i for i, (a, b) in enumerate(zip(here, there)) if a != b), min(len(here), len(there)))
        return shared, -len(there)

    best = max(nearness(m) for m in matches)
    chosen = [m for m in matches if nearness(m) == best]
    return chosen if len(chosen) == 1 else matches


def _attribute_as_written(self) -> list[str]:
    """An attribute's, property's or constant's docstring as written.

    Napoleon reads a first line ``X: Y`` as the type ``X``; dynshape's first lines are sentences
    ("Digest of the problem's content: robot, path, ..."), and types come from the annotations.
    """
    return self.__class__(self._dedent(self._consume_to_end()), self._config).lines()


def _no_object_base(app, name, obj, options, bases: list) -> None:
    """No "Bases: object" line under every plain class."""
    if bases == [object]:
        bases.clear()


def setup(app):
    from sphinx.domains.python import PythonDomain
    from sphinx.ext.napoleon.docstring import GoogleDocstring

    GoogleDocstring._parse_attribute_docstring = _attribute_as_written
    app.connect("autodoc-process-bases", _no_object_base)

    class PythonDomainNearestFirst(PythonDomain):
        """Python domain whose fuzzy look-up prefers the target nearest the reference."""

        def find_obj(self, env, modname, classname, name, type, searchmode=0):
            matches = super().find_obj(env, modname, classname, name, type, searchmode)
            return _nearest(modname, name, matches) if len(matches) > 1 else matches

    app.add_domain(PythonDomainNearestFirst, override=True)
    app.connect("missing-reference", _link_reexported)

"""Sphinx configuration of the zihdesign documentation site.

Build (warnings are errors; the notebooks are executed):

    pip install -e '.[docs]'
    python -m sphinx -W --keep-going -b html docs docs/_build/html

While editing pages, skip the notebook execution with ``-D nb_execution_mode=off``.
No extension here fetches anything from the network at build time (no intersphinx).
"""

from __future__ import annotations

import importlib
import inspect
import os
import re
import shutil
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent

# Document (and execute the notebooks against) this checkout's zihdesign, installed or not:
# the notebook kernels are separate processes, so they get it through PYTHONPATH.
sys.path.insert(0, str(ROOT))
os.environ["PYTHONPATH"] = os.pathsep.join(
    p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p
)

import zihdesign  # noqa: E402

project = "zihdesign"
author = "zihdesign developers"
copyright = "zihdesign developers"
release = version = zihdesign.__version__

extensions = [
    "myst_nb",  # MyST Markdown pages and Jupyter notebooks (brings myst_parser)
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "sphinx.ext.mathjax",  # the HTML links MathJax; nothing is fetched at build time
]

templates_path = ["_templates"]
exclude_patterns = [
    "_build",
    "**/.ipynb_checkpoints",
    "Thumbs.db",
    ".DS_Store",
    # of notebooks/ only the notebooks themselves, not what a run may leave beside them
    "notebooks/*/**",
    "notebooks/**.md",
    "notebooks/**.rst",
]
root_doc = "index"
# Unlabelled code (indented formulas, bare ``` fences) is shown as it is, not lexed.
highlight_language = "none"

# --- HTML -----------------------------------------------------------------------------
html_theme = "furo"
html_title = f"zihdesign {release}"
html_static_path: list[str] = []

# --- MyST and MyST-NB -----------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3  # [text](page.md#a-heading) links resolve
# The notebooks in notebooks/ are reached through the docs/notebooks symlink (kernels then
# run in notebooks/ itself, so their relative paths such as "../examples/" hold).
nb_execution_mode = "force"  # execute every notebook at every build
nb_execution_timeout = 1800  # seconds per cell
nb_execution_raise_on_error = True  # an exception in a notebook fails the build
nb_execution_show_tb = True
nb_merge_streams = True

# --- API reference: autodoc, autosummary, numpydoc ------------------------------------
autosummary_generate = True
autodoc_member_order = "groupwise"
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
python_use_unqualified_type_names = True
add_module_names = False
numpydoc_show_class_members = False  # the class template lists members with autodoc
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()

# The packages of the API reference: those docs/reference/index.rst lists (one place to add
# a package). What each page shows comes from the package's __all__, read here, so a name
# added to or moved between packages appears without editing the docs.
API_PACKAGES = re.findall(
    r"^   (zihdesign[\w.]*)\s*$",
    (DOCS / "reference" / "index.rst").read_text(encoding="utf-8"),
    re.MULTILINE,
)


def _home(package: str, name: str, obj: object, modules: dict) -> str | None:
    """The documented package that defines ``obj``, when it is not ``package``: a
    re-export (zihdesign.Graph is zihdesign.graph.Graph) is linked, not documented twice."""
    defined_in = getattr(obj, "__module__", None)
    if not isinstance(defined_in, str) or inspect.ismodule(obj):
        return None
    owners = [
        p
        for p, mod in modules.items()
        if name in mod.__all__
        and getattr(mod, name, None) is obj
        and (defined_in == p or defined_in.startswith(p + "."))
    ]
    owner = max(owners, key=len, default=package)  # the most specific package
    return None if owner == package else owner


def _public_api() -> dict[str, dict[str, list[str]]]:
    modules = {p: importlib.import_module(p) for p in API_PACKAGES}
    api: dict[str, dict[str, list[str]]] = {}
    for package, mod in modules.items():
        groups: dict[str, list[str]] = {
            k: [] for k in ("classes", "functions", "exceptions", "data", "modules", "elsewhere")
        }
        for name in mod.__all__:  # getattr also resolves the lazy (PEP 562) names
            obj = getattr(mod, name)
            home = _home(package, name, obj, modules)
            if home is not None:
                groups["elsewhere"].append(f"{home}.{name}")
            elif inspect.ismodule(obj):
                groups["modules"].append(f"{package}.{name}")
            elif inspect.isclass(obj) and issubclass(obj, BaseException):
                groups["exceptions"].append(f"{package}.{name}")
            elif inspect.isclass(obj):
                groups["classes"].append(f"{package}.{name}")
            elif callable(obj):
                groups["functions"].append(f"{package}.{name}")
            else:
                groups["data"].append(f"{package}.{name}")
        # relative to the page's module (autosummary wants the current module left out)
        api[package] = {
            key: [n[len(package) + 1 :] if n.startswith(package + ".") else n for n in names]
            for key, names in groups.items()
        }
    return api


autosummary_context = {"zih_api": _public_api()}


def _constant_doc(fullname: str, obj: object) -> list[str]:
    """The ``#:`` comment or docstring of a constant where it is assigned: a package
    re-exports its constants from private modules, whose source autodoc does not read."""
    from sphinx.pycode import ModuleAnalyzer, PycodeError

    package, _, name = fullname.rpartition(".")
    for modname, mod in sorted(sys.modules.items()):
        if not (modname == package or modname.startswith(package + ".")):
            continue
        if getattr(mod, name, None) is not obj:
            continue
        try:
            docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
        except PycodeError:
            continue
        if ("", name) in docs:
            return list(docs[("", name)])
    return []


def _process_docstring(app, what, name, obj, options, lines):
    # A constant without a doc comment would show the docstring of its type (tuple, str).
    if (
        what in ("data", "attribute")
        and lines
        and "\n".join(lines).strip() == (inspect.cleandoc(type(obj).__doc__ or ""))
    ):
        lines[:] = _constant_doc(name, obj) if what == "data" else []


def _process_signature(app, what, name, obj, options, signature, return_annotation):
    # A dataclass field with default_factory shows as "= <factory>", which the Python
    # domain cannot parse: the whole signature would then print as raw text.
    if signature and "<factory>" in signature:
        signature = signature.replace("<factory>", "...")
    return signature, return_annotation


def setup(app):
    app.connect("autodoc-process-docstring", _process_docstring, priority=100)
    app.connect("autodoc-process-signature", _process_signature)


# The generated pages are rewritten at every build; remove the old ones so that a name
# gone from __all__ leaves no orphan page behind (an orphan is a warning under -W).
shutil.rmtree(DOCS / "reference" / "api", ignore_errors=True)

# Warnings that come from the code's docstrings and cannot be fixed in docs/ are listed
# here, each with the object it comes from (none at present).
suppress_warnings: list[str] = []

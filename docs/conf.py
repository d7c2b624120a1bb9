"""Sphinx configuration of fovit's documentation site (``pip install -e ".[docs]"``).

Build it as ``.ci/run`` does, with every warning an error (a broken link, a missing anchor or a
reference to nothing fails)::

    python -m sphinx -W --keep-going -n -b html docs docs/_build/html

The pages are the Markdown files of ``docs/`` (MyST) and the README as the home page; the API
reference is generated from the docstrings (autodoc + napoleon, Google style). Cross-references in
docstrings (``:class:`Foveator```) resolve like Python names: relative to the module they are
written in (its class, its module, its imports, even those in functions or under
``TYPE_CHECKING``) or as a full dotted path (``fovit``'s lazy top-level names included). A name of
another project (torch, numpy) renders as code without a link, as there is no network to fetch
their inventories from, and so does a fovit name that exists but has no entry (a constant without
a docstring); a name that does not exist is an error.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import os
import sys
from pathlib import Path
from typing import Any, TypeVar

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "disable")  # importing the simulator's modules needs no GL

project = "fovit"
author = "fovit contributors"
copyright = "fovit contributors"  # noqa: A001 - Sphinx's name

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "**/_build"]
# the generated results are a page of their own (docs/results/table3.md), linked, not copied
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]
suppress_warnings: list[str] = []

# members defined in each module (a package's lazy re-exports are documented where they live)
autodoc_default_options = {
    "members": True,
    "undoc-members": True,  # every public name, so a docstring can refer to any of them
    "no-value": True,  # constants by name and docstring, not by a long repr
    "ignore-module-all": True,
    "show-inheritance": True,
}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
autodoc_inherit_docstrings = False  # torch.nn.Module.forward's text is not ours
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = (
    True  # a class's Attributes: section as a field list; the members document themselves
)
napoleon_attr_annotations = False  # the signatures show the types
# fovit's own section names: a module's call signature, a class's class-level attributes
napoleon_custom_sections = [("Forward", "params_style"), ("Class attributes", "Attributes")]
nitpicky = True

html_theme = "furo"
html_title = "fovit"
html_static_path: list[str] = []

PACKAGES = ("fovit", "fovit_robot")


_MISSING = object()


def _lookup(dotted: str) -> Any:
    """The object at a dotted path (the longest importable module, then attributes), or _MISSING."""
    parts = dotted.split(".")
    for split in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        try:
            for part in parts[split:]:
                obj = getattr(obj, part)
        except AttributeError:
            return _MISSING
        return obj
    return _MISSING


def _canonical(obj: Any) -> str | None:
    """The dotted name under which autodoc documents ``obj`` (that of its defining module)."""
    if inspect.ismodule(obj):
        return obj.__name__
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if not isinstance(module, str) or not isinstance(qualname, str):
        return None
    return f"{module}.{qualname}"


def _missing_reference(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    """Resolve a Python reference the way the name resolves where it is written (see the module
    docstring); a name that resolves nowhere stays unresolved, which fails the build."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    module, cls = node.get("py:module"), node.get("py:class")
    candidates = [f"{module}.{cls}.{target}"] if module and cls else []
    candidates += [f"{module}.{target}"] if module else []
    obj, found_at = _MISSING, target
    for found_at in [*candidates, target]:  # noqa: B007 - the name it was found under is kept
        obj = _lookup(found_at)
        if obj is not _MISSING:
            break
    if obj is _MISSING and module:  # imported in a function, or for type checking only
        head, _, rest = target.partition(".")
        bound = _imported_from(module, head)
        if bound and bound.split(".")[0] not in PACKAGES:
            return contnode
        if bound:
            found_at = f"{bound}.{rest}" if rest else bound
            obj = _lookup(found_at)
    if obj is _MISSING:
        return None if target.split(".")[0] in PACKAGES or not _external(target) else contnode
    if isinstance(obj, TypeVar):
        return contnode  # a signature's type variable: no page of its own
    canonical = _canonical(obj) or found_at  # module-level data has no __qualname__
    if canonical.split(".")[0] not in PACKAGES:
        return contnode  # another project's object (torch.Tensor, pathlib.Path, ...)
    domain = env.get_domain("py")
    for name in dict.fromkeys([canonical, found_at]):
        for role in (node["reftype"], "obj"):
            found = domain.resolve_xref(
                env, node["refdoc"], app.builder, role, name, node, contnode
            )
            if found is not None:
                return found
    # the name exists but has no entry of its own (a constant without a docstring, a private
    # helper): the reference is right, it just has nowhere to link to
    return contnode


def _imported_from(module: str, name: str) -> str | None:
    """The full name that ``module``'s source binds ``name`` to with an import anywhere (in a
    function, under ``TYPE_CHECKING``), or None."""
    spec = importlib.util.find_spec(module)
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    for node in ast.walk(ast.parse(Path(spec.origin).read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name:
                    return f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname == name:
                    return alias.name
                if alias.asname is None and alias.name.split(".")[0] == name:
                    return name
    return None


def _external(target: str) -> bool:
    """A name of Python's standard library or of a dependency that no fovit module binds (a
    ``TYPE_CHECKING``-only import, an annotation of a third-party type)."""
    head = target.split(".")[0]
    return head in sys.stdlib_module_names or head in EXTERNAL_MODULES


EXTERNAL_MODULES = {"torch", "numpy", "np", "nn", "cv2", "mujoco", "gymnasium", "pyarrow", "av"}


def _skip_member(app: Any, what: str, name: str, obj: Any, skip: bool, options: Any) -> bool | None:
    """Skip a named tuple's field properties: the class's ``Attributes:`` section says what each
    field holds."""
    if (getattr(obj, "__doc__", None) or "").startswith("Alias for field number"):
        return True
    return None


def _napoleon_but_not_for_data(app: Any) -> None:
    """Napoleon reads an attribute's or a constant's docstring as ``type: description`` (its
    inline attribute form), which turns ``Upper bound of X: beyond it ...`` into a type; fovit's
    attribute docstrings are prose, so napoleon converts only functions, classes and modules."""
    from sphinx.ext import napoleon

    listeners = app.events.listeners["autodoc-process-docstring"]
    for listener in list(listeners):
        if listener.handler is napoleon._process_docstring:
            app.disconnect(listener.id)

            def process(
                app: Any, what: str, name: str, obj: Any, options: Any, lines: list
            ) -> None:
                if what not in ("attribute", "data", "property"):
                    napoleon._process_docstring(app, what, name, obj, options, lines)

            app.connect("autodoc-process-docstring", process, priority=listener.priority)


def _dataclass_defaults(
    app: Any,
    what: str,
    name: str,
    obj: Any,
    options: Any,
    signature: str | None,
    annotation: str | None,
) -> tuple[str | None, str | None]:
    """A dataclass field's ``default_factory`` shows as ``<factory>``, which is not Python: Sphinx
    would then split the signature at every comma (``dict[str`` | ``int]``)."""
    if signature:
        signature = signature.replace("<factory>", "...")
    return signature, annotation


def setup(app: Any) -> dict[str, Any]:
    _napoleon_but_not_for_data(app)
    app.connect("autodoc-process-signature", _dataclass_defaults)
    app.connect("missing-reference", _missing_reference)
    app.connect("autodoc-skip-member", _skip_member)
    return {"parallel_read_safe": True}

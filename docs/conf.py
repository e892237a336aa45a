"""Sphinx configuration of the torchrl-airl documentation (``make docs``)."""

import ast
import importlib
import inspect
import pkgutil
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torchrl_airl  # noqa: E402

# --- API reference: one page per package or module, written from the library's __all__ ----------
# The pages are generated here, at every build, so that a public name added to the library is in
# the reference without editing them (commit the pages the build changes).
API_MODULES = (
    "modules envs objectives trainers planners feef transforms wrappers symmetry tactile "
    "hardware checks"
).split()


def _is_data(obj) -> bool:
    return not (
        inspect.isclass(obj)
        or inspect.isroutine(obj)
        or inspect.ismodule(obj)
        or getattr(obj, "__module__", None) == "typing"
    )


def _api_page(name: str) -> str:
    full = f"torchrl_airl.{name}"
    module = importlib.import_module(full)
    title = f"``{full}``"
    lines = [title, "=" * len(title), "", f".. automodule:: {full}", "   :members:", ""]
    losses = [k for k in module.__all__ if hasattr(getattr(module, k), "_AcceptedKeys")]
    if losses:
        lines += ["Keys", "----", ""]
        lines += ["The tensordict keys each loss reads, with their defaults; ``set_keys`` changes"]
        lines += ["them and rejects any other name.", ""]
        lines += [f".. autoclass:: {full}.{k}._AcceptedKeys\n   :members:\n" for k in losses]
    data = [k for k in module.__all__ if _is_data(getattr(module, k))]
    if data:
        lines += ["Constants", "---------", ""]
        lines += [f".. autodata:: {full}.{k}\n" for k in data]
    if hasattr(module, "__path__"):
        public = set(module.__all__)
        lines += ["Submodules", "----------", ""]
        lines += ["Each object above is documented once, at the path it is imported from; a"]
        lines += ["submodule lists here only what the package does not re-export.", ""]
        for info in pkgutil.iter_modules(module.__path__):
            if info.name.startswith("_"):
                continue
            sub = importlib.import_module(f"{full}.{info.name}")
            extra = [k for k in sub.__all__ if k not in public]
            routines = [k for k in extra if not _is_data(getattr(sub, k))]
            lines += [f".. automodule:: {full}.{info.name}"]
            if routines:
                lines += [f"   :members: {', '.join(routines)}"]
            lines += [""]
            lines += [
                f".. autodata:: {full}.{info.name}.{k}\n"
                for k in extra
                if _is_data(getattr(sub, k))
            ]
    return "\n".join(lines)


def write_api_pages(folder: Path) -> None:
    """``api/<module>.rst`` per entry of :data:`API_MODULES` and ``api/index.rst``."""
    pages = {f"{n}.rst": _api_page(n) for n in API_MODULES}
    index = ["API reference", "=============", ""]
    index += ["Every public class, function and constant of the library, generated from the"]
    index += ["docstrings. One page per package or module, named as it is imported"]
    index += ["(``from torchrl_airl.modules import WorldModel``).", ""]
    index += [".. toctree::", "   :maxdepth: 1", "", *(f"   {n}" for n in API_MODULES)]
    pages["index.rst"] = "\n".join(index) + "\n"
    folder.mkdir(exist_ok=True)
    for name, text in pages.items():
        path = folder / name
        if not path.exists() or path.read_text() != text:
            path.write_text(text)


write_api_pages(Path(__file__).resolve().parent / "api")

project = "torchrl-airl"
author = "torchrl-airl contributors"
copyright = "torchrl-airl contributors, MIT License"
release = torchrl_airl.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
root_doc = "index"

myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

html_theme = "furo"
html_title = f"torchrl-airl {release}"
html_static_path: list[str] = []

autodoc_member_order = "bysource"
autodoc_default_options = {"show-inheritance": True, "undoc-members": True}
autodoc_inherit_docstrings = False  # a base class's docstring speaks of the base's attributes
autodoc_typehints = "description"
autodoc_class_signature = "mixed"
autodoc_typehints_description_target = "documented_params"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True  # a dataclass's "Attributes:" once, not beside autodoc's own entries
napoleon_preprocess_types = True


# Every cross-reference must resolve. There is no internet at build time, so no intersphinx:
# references into third-party packages (which ship no inventory here) are the only ones let pass.
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(torch|tensordict|torchrl|numpy|np|gymnasium|gym|cv2|scipy|matplotlib)(\..*)?"),
    (r"py:.*", r"(pathlib|collections|os|threading|concurrent|enum|dataclasses)\..*"),
    # the same third-party names as docstrings and annotations write them, unqualified
    (
        r"py:class",
        r"Tensor|Module|TensorSpec|Bounded|TensorDictBase|TensorDictParams|NestedKey|ActType|ObsType",
    ),
]


def resolve_public_path(app, env, node, contnode):
    """Resolve a reference to a library object by the path it is documented at.

    The API reference documents each object once, at the package that re-exports it
    (``torchrl_airl.modules.WorldModel``), while a docstring may name it by its defining module
    (``torchrl_airl.modules.world_model.WorldModel``) or by a name imported into its module. The
    reference is resolved by importing what it names from the docstring's module and finding
    where that same Python object is documented; a name that is no Python object stays an error.
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    context = node.get("py:module") or ""
    if not (target.startswith("torchrl_airl") or context.startswith("torchrl_airl")):
        return None
    obj = _lookup(target, context, node.get("py:class"))
    if obj is None:
        return None
    domain = env.get_domain("py")
    for name in _documented_names(env, domain).get(id(obj), ()):
        if name.rsplit(".", 1)[-1] != target.rsplit(".", 1)[-1]:
            continue  # equal constants (interned numbers and strings) under another name
        objtype = domain.objects[name].objtype
        role = {
            "class": "class",
            "exception": "exc",
            "function": "func",
            "method": "meth",
            "data": "data",
            "attribute": "attr",
            "property": "attr",
            "module": "mod",
        }
        found = domain.resolve_xref(
            env, node["refdoc"], app.builder, role.get(objtype, "obj"), name, node, contnode
        )
        if found is not None:
            return found
    return None


def _lookup(target, context, classname):
    """The Python object ``target`` names, seen from module ``context`` (and class), or None."""
    candidates = [target]
    if context:
        if classname:
            candidates.append(f"{context}.{classname}.{target}")
        candidates.append(f"{context}.{target}")
    for dotted in candidates:
        parts = dotted.split(".")
        for split in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:split]))
            except ImportError:
                continue
            try:
                for attr in parts[split:]:
                    obj = (
                        inspect.getattr_static(obj, attr)
                        if inspect.isclass(obj)
                        else getattr(obj, attr)
                    )
            except AttributeError:
                break
            if isinstance(obj, (staticmethod, classmethod)):
                obj = obj.__func__
            return obj
    return None


def _documented_names(env, domain):
    """Map id(Python object) -> names it is documented under, built once per build."""
    cache = getattr(env, "_public_paths", None)
    if cache is None or cache[0] != len(domain.objects):
        table = {}
        for name in domain.objects:
            obj = _lookup(name, "", None)
            if obj is not None:
                table.setdefault(id(obj), []).append(name)
        cache = (len(domain.objects), table)
        env._public_paths = cache
    return cache[1]


def constant_comment(app, what, name, obj, options, lines):
    """A constant's doc: the comment block above its assignment, not its type's docstring.

    The library documents a constant by the comment above it (what it is, and its source: the
    paper, a configuration, a measurement); autodoc would otherwise show ``tuple``'s docstring.
    """
    if what != "data" or not name.startswith("torchrl_airl."):
        return
    lines[:] = []
    module_name, attr = name.rsplit(".", 1)
    for source_module in _modules_under(module_name):
        if getattr(source_module, attr, None) is not obj:
            continue
        comment = _comment_above(inspect.getsource(source_module), attr)
        if comment is not None:
            lines[:] = [*comment, ""]
            return


def _modules_under(module_name):
    module = importlib.import_module(module_name)
    yield module
    for info in pkgutil.walk_packages(getattr(module, "__path__", []), module_name + "."):
        if not info.name.endswith("__main__"):
            yield importlib.import_module(info.name)


def _comment_above(source, attr):
    """The ``#`` lines right above the top-level assignment of ``attr`` in ``source``, or None."""
    lines = source.splitlines()
    for node in ast.parse(source).body:
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        if any(isinstance(t, ast.Name) and t.id == attr for t in targets):
            above = []
            row = node.lineno - 2
            while row >= 0 and lines[row].lstrip().startswith("#"):
                above.insert(0, lines[row].lstrip()[1:].strip())
                row -= 1
            # plain comments, not reST: literal ``code``, and no |substitutions|
            return [re.sub(r"`([^`]+)`", r"``\1``", line).replace("|", "\\|") for line in above]
    return None


def setup(app):
    app.connect("missing-reference", resolve_public_path)
    app.connect("autodoc-process-docstring", constant_comment)

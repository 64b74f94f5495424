"""The hand-written stubs ``topo_slam/_core.pyi`` match the compiled extension.

With mypy installed, ``mypy.stubtest`` compares them with the runtime. Without it, a
plain-Python check does the essential part: it parses the stub with ``ast`` and compares
public names, class members, parameter names, kinds and defaults with ``inspect`` of the
runtime objects, and checks the annotated return types against real values.

The stub's docstrings and signatures are a checked copy of the binding's: every docstring
the binding sets (``///`` comments in ``rust/python/src``) must equal the stub's, and every
``__text_signature__`` must be the stub's signature without its annotations. A change on
one side fails here with a diff until the other side follows. Names only the stub has
(``TypedDict``s and aliases for type checkers) must be private.
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import inspect
import subprocess
import sys
import types
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

import topo_slam
from topo_slam import _core

PACKAGE_DIR = Path(topo_slam.__file__).resolve().parent
STUB = PACKAGE_DIR / "_core.pyi"

# Dunder methods that are part of a class's interface: a stub must declare them exactly
# when the runtime class defines them itself. (The rich comparisons that pyo3 fills in
# beside ``__eq__`` return NotImplemented and are inherited from ``object`` in the stub.)
INTERFACE_DUNDERS = {
    "__len__",
    "__eq__",
    "__iter__",
    "__getitem__",
    "__contains__",
    "__call__",
    "__bool__",
    "__enter__",
    "__exit__",
}


# --------------------------------------------------------------------------------------
# Installed files
# --------------------------------------------------------------------------------------


def test_stub_and_marker_are_in_the_installed_package():
    assert (PACKAGE_DIR / "py.typed").is_file()
    assert STUB.is_file()
    # The stub sits beside the extension module it describes.
    assert Path(_core.__file__).resolve().parent == PACKAGE_DIR
    assert Path(_core.__file__).name.startswith("_core.")


# --------------------------------------------------------------------------------------
# mypy.stubtest
# --------------------------------------------------------------------------------------


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed")
def test_stubtest_reports_no_errors(tmp_path):
    # networkx ships no type information (types-networkx is a separate package); the
    # stub's ``nx.MultiGraph`` then degrades to Any instead of failing the whole build.
    # This is configuration, not an allowlist: every object of the stub is still checked.
    config = tmp_path / "mypy.ini"
    config.write_text("[mypy]\n\n[mypy-networkx.*]\nignore_missing_imports = True\n")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mypy.stubtest",
            "topo_slam._core",
            "--mypy-config-file",
            str(config),
        ],
        cwd=tmp_path,  # keeps the mypy cache out of the project
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success" in proc.stdout


# What the options' TypedDicts promise: ``TopoSlam(degree, z, **slam.options)`` type-checks,
# and a key set to a value of the wrong type does not.
OPTIONS_USE = """
from topo_slam import TopoSlam

slam = TopoSlam(2, 1.0, edge_noise=1.0, vertex_noise=1.0)
again = TopoSlam(2, 1.0, **slam.options)
paper = TopoSlam(2, 1.0, edge_noise=[1.0], vertex_noise=1.0, **TopoSlam.default_options())
gate: float | None = again.options["gate"]
"""
OPTIONS_MISUSE = """
from topo_slam import TopoSlam

options = TopoSlam.default_options()
options["on_limit"] = "ignore"
"""


@pytest.mark.skipif(importlib.util.find_spec("mypy") is None, reason="mypy is not installed")
@pytest.mark.parametrize(("source", "errors"), [(OPTIONS_USE, 0), (OPTIONS_MISUSE, 1)])
def test_options_are_typed_as_the_constructor_keywords(tmp_path, source, errors):
    from mypy import api

    (tmp_path / "use.py").write_text(source)
    config = tmp_path / "mypy.ini"
    config.write_text("[mypy]\nstrict = True\n\n[mypy-networkx.*]\nignore_missing_imports = True\n")
    out, err, status = api.run(
        [str(tmp_path / "use.py"), "--config-file", str(config), "--cache-dir", str(tmp_path)]
    )
    found = [line for line in out.splitlines() if ": error:" in line]
    assert len(found) == errors, out + err
    if errors:
        assert "on_limit" in found[0], found


# --------------------------------------------------------------------------------------
# Plain-Python check: parse the stub
# --------------------------------------------------------------------------------------


def _tree() -> ast.Module:
    return ast.parse(STUB.read_text(), filename=str(STUB))


def _top_level(tree: ast.Module) -> dict[str, ast.AST]:
    out: dict[str, ast.AST] = {}
    for node in tree.body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
        elif isinstance(node, ast.Assign):
            for target in node.targets:
                if isinstance(target, ast.Name):
                    out[target.id] = node
    return out


def _decorators(node: ast.FunctionDef | ast.ClassDef) -> set[str]:
    names = set()
    for d in node.decorator_list:
        if isinstance(d, ast.Name):
            names.add(d.id)
        elif isinstance(d, ast.Attribute):
            names.add(d.attr)
    return names


def _members(cls: ast.ClassDef) -> dict[str, ast.AST]:
    out: dict[str, ast.AST] = {}
    for node in cls.body:
        if isinstance(node, ast.FunctionDef):
            out[node.name] = node
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            out[node.target.id] = node
    return out


def _public(name: str) -> bool:
    return not name.startswith("_")


STUB_TOP = _top_level(_tree())
# Names for type checkers only (the TypedDicts of ``TopoSlam.options``, aliases).
TYPING_ONLY = {n for n in STUB_TOP if not hasattr(_core, n) and not n.startswith("__")}
STUB_CLASSES = {
    n: c for n, c in STUB_TOP.items() if isinstance(c, ast.ClassDef) and n not in TYPING_ONLY
}
STUB_FUNCTIONS = {n: f for n, f in STUB_TOP.items() if isinstance(f, ast.FunctionDef)}
TYPED_DICTS = {
    n: c for n, c in STUB_TOP.items() if isinstance(c, ast.ClassDef) and n in TYPING_ONLY
}
ALIASES = {
    n: a.value for n, a in STUB_TOP.items() if isinstance(a, ast.Assign) and n in TYPING_ONLY
}
RUNTIME_PUBLIC = {n for n in dir(_core) if _public(n)}


def test_names_only_the_stub_has_are_private_typing_helpers():
    assert TYPING_ONLY == set(TYPED_DICTS) | set(ALIASES)
    assert all(n.startswith("_") for n in TYPING_ONLY), sorted(TYPING_ONLY)
    for name, node in TYPED_DICTS.items():
        assert {ast.unparse(b) for b in node.bases} <= {"TypedDict"} | set(TYPED_DICTS), name


def test_public_names_match():
    stub_public = {n for n in STUB_TOP if _public(n)}
    assert stub_public == RUNTIME_PUBLIC
    stub_all = ast.literal_eval(STUB_TOP["__all__"].value)
    assert sorted(stub_all) == sorted(_core.__all__)
    assert set(stub_all) == RUNTIME_PUBLIC
    # The package re-exports exactly the engine's names, and adds the presets.
    assert set(topo_slam.__all__) == RUNTIME_PUBLIC | {"presets"}


def _documented():
    """``(where, stub node)`` of every object of the stub that carries a docstring."""
    yield "the module", _tree()
    for name, node in STUB_TOP.items():
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            yield name, node
        if isinstance(node, ast.ClassDef):
            for member, sub in _members(node).items():
                if isinstance(sub, ast.FunctionDef):
                    yield f"{name}.{member}", sub


def test_every_stub_docstring_opens_with_a_one_line_summary():
    # PEP 257: a summary line, then (if there is more) a blank line and the details.
    for where, node in _documented():
        doc = ast.get_docstring(node)
        assert doc, f"{where} has no docstring"
        lines = doc.splitlines()
        assert lines[0].endswith("."), f"{where}: the summary is not one line"
        assert len(lines) == 1 or (lines[1] == "" and len(lines) > 2), (
            f"{where}: a blank line must separate the summary from the details"
        )


def _runtime_attr(owner: type, member: str):
    attr = inspect.getattr_static(owner, member)
    return attr.__func__ if isinstance(attr, staticmethod) else attr


def _set_by_binding(member: str, attr) -> bool:
    """Whether the binding gives ``attr`` its docstring and signature.

    pyo3 implements ``__new__``, ``__len__``, ``__eq__``... as type slots, whose docstrings
    and signatures are CPython's ("Return len(self)."); the stub documents them itself.
    """
    return not (member == "__new__" or isinstance(attr, types.WrapperDescriptorType))


def _runtime_counterparts():
    """``(where, stub node, runtime object)`` of every stub object the binding documents."""
    yield "the module", _tree(), _core
    for name in sorted(RUNTIME_PUBLIC):
        node, runtime = STUB_TOP[name], getattr(_core, name)
        yield name, node, runtime
        if not isinstance(node, ast.ClassDef) or issubclass(runtime, BaseException):
            continue
        for member, sub in _members(node).items():
            attr = _runtime_attr(runtime, member)
            if isinstance(sub, ast.FunctionDef) and _set_by_binding(member, attr):
                yield f"{name}.{member}", sub, attr


def test_docstrings_match_the_binding():
    diffs = []
    for where, node, runtime in _runtime_counterparts():
        stub_doc = ast.get_docstring(node) or ""
        runtime_doc = inspect.cleandoc(runtime.__doc__ or "")
        if stub_doc != runtime_doc:
            diffs += difflib.unified_diff(
                runtime_doc.splitlines(),
                stub_doc.splitlines(),
                f"{where} (binding)",
                f"{where} (_core.pyi)",
                lineterm="",
            )
    assert not diffs, "docstrings differ; make both sides say the same:\n" + "\n".join(diffs)


def _text_signature(fn: ast.FunctionDef, first: str | None) -> str:
    """``fn``'s signature as CPython writes ``__text_signature__``: no annotations, the
    bound first parameter as ``first`` (``$self``) or dropped (``None``)."""
    a = fn.args
    positional = a.posonlyargs + a.args
    defaults = [None] * (len(positional) - len(a.defaults)) + list(a.defaults)
    params = [
        p.arg + ("" if d is None else "=" + ast.unparse(d)) for p, d in zip(positional, defaults)
    ]
    if a.posonlyargs:
        params.insert(len(a.posonlyargs), "/")
    if a.vararg:
        params.append("*" + a.vararg.arg)
    elif a.kwonlyargs:
        params.append("*")
    params += [
        p.arg + ("" if d is None else "=" + ast.unparse(d))
        for p, d in zip(a.kwonlyargs, a.kw_defaults)
    ]
    if a.kwarg:
        params.append("**" + a.kwarg.arg)
    if "staticmethod" not in _decorators(fn) and first != "function":
        params = ([first] if first else []) + params[1:]
    return "(" + ", ".join(params) + ")"


def _signature_counterparts():
    """``(where, stub signature, runtime __text_signature__)`` of every binding callable."""
    for name, fn in STUB_FUNCTIONS.items():
        yield name, _text_signature(fn, "function"), getattr(_core, name).__text_signature__
    for name, cls in STUB_CLASSES.items():
        runtime = getattr(_core, name)
        for member, sub in _members(cls).items():
            if not isinstance(sub, ast.FunctionDef) or "property" in _decorators(sub):
                continue
            if member == "__new__" and not issubclass(runtime, BaseException):
                # pyo3 gives the constructor's signature to the class (without ``cls``).
                yield f"{name}()", _text_signature(sub, None), runtime.__text_signature__
                continue
            attr = _runtime_attr(runtime, member)
            if _set_by_binding(member, attr):
                yield f"{name}.{member}", _text_signature(sub, "$self"), attr.__text_signature__


def test_text_signatures_match_the_binding():
    cases = list(_signature_counterparts())
    assert {w for w, _, _ in cases} >= {"TopoSlam()", "TopoSlam.run", "TopoSlam.load", "genus"}
    diffs = [
        f"{where}:\n  binding   {runtime}\n  _core.pyi {stub}"
        for where, stub, runtime in cases
        if stub != runtime
    ]
    assert not diffs, "signatures differ:\n" + "\n".join(diffs)


@pytest.mark.parametrize("name", sorted(RUNTIME_PUBLIC))
def test_kind_of_each_name(name):
    runtime = getattr(_core, name)
    node = STUB_TOP[name]
    if inspect.isclass(runtime):
        assert isinstance(node, ast.ClassDef), name
    else:
        assert callable(runtime)
        assert isinstance(node, ast.FunctionDef), name


@pytest.mark.parametrize("name", sorted(STUB_CLASSES))
def test_class_bases_and_finality(name):
    node, runtime = STUB_CLASSES[name], getattr(_core, name)
    stub_bases = [ast.unparse(b) for b in node.bases]
    runtime_bases = [b.__name__ for b in runtime.__bases__ if b is not object]
    assert stub_bases == runtime_bases
    try:
        type("Sub", (runtime,), {})
        subclassable = True
    except TypeError:
        subclassable = False
    assert ("final" in _decorators(node)) == (not subclassable), (
        f"{name}: @final in the stub must say the runtime class cannot be subclassed"
    )


def _runtime_members(cls: type) -> set[str]:
    own = set(vars(cls))
    public = {n for n in own if _public(n)}
    dunders = {n for n in own if n in INTERFACE_DUNDERS}
    if getattr(cls, "__text_signature__", None) is not None:
        dunders.add("__new__")  # a Python-visible constructor
    if "__hash__" in own and cls.__hash__ is None:
        dunders.add("__hash__")  # unhashable: the stub must say so
    return public | dunders


@pytest.mark.parametrize(
    "name", sorted(n for n in STUB_CLASSES if not issubclass(getattr(_core, n), BaseException))
)
def test_class_members_match(name):
    node, runtime = STUB_CLASSES[name], getattr(_core, name)
    members = _members(node)
    stub_names = {n for n in members if _public(n) or n in INTERFACE_DUNDERS | {"__new__"}}
    if "__hash__" in members:
        stub_names.add("__hash__")
    assert stub_names == _runtime_members(runtime)
    for member, sub in members.items():
        if member == "__hash__":
            assert runtime.__hash__ is None
            continue
        attr = inspect.getattr_static(runtime, member)
        if isinstance(sub, ast.FunctionDef) and "property" in _decorators(sub):
            assert inspect.isdatadescriptor(attr), f"{name}.{member} is not a property"
        elif isinstance(sub, ast.FunctionDef):
            assert callable(attr), f"{name}.{member} is not a method"
            assert not inspect.isdatadescriptor(attr), f"{name}.{member} is a property"


def _properties(cls_name: str) -> list[str]:
    return [
        m
        for m, node in _members(STUB_CLASSES[cls_name]).items()
        if isinstance(node, ast.FunctionDef) and "property" in _decorators(node)
    ]


def test_properties_are_read_only(slam):
    # The stub declares no setters, so the runtime must refuse assignment.
    objects = {
        "TopoSlam": slam,
        "Hypothesis": slam.best(),
        "StepReport": _core.TopoSlam(1, 1.0, edge_noise=1, vertex_noise=1).step(0, 1, 1, 1),
    }
    exceptions = {n for n in STUB_CLASSES if issubclass(getattr(_core, n), Exception)}
    assert set(objects) == set(STUB_CLASSES) - exceptions
    for cls_name, obj in objects.items():
        for member in _properties(cls_name):
            before = getattr(obj, member)
            with pytest.raises(AttributeError):
                setattr(obj, member, before)


# --------------------------------------------------------------------------------------
# Signatures
# --------------------------------------------------------------------------------------

_KINDS = inspect.Parameter


def _stub_params(fn: ast.FunctionDef, drop_first: bool):
    """``[(name, kind, default node or None)]`` of a stub function."""
    a = fn.args
    positional = [(p, _KINDS.POSITIONAL_ONLY) for p in a.posonlyargs]
    positional += [(p, _KINDS.POSITIONAL_OR_KEYWORD) for p in a.args]
    defaults = [None] * (len(positional) - len(a.defaults)) + list(a.defaults)
    out = [(p.arg, kind, d) for (p, kind), d in zip(positional, defaults)]
    if a.vararg:
        out.append((a.vararg.arg, _KINDS.VAR_POSITIONAL, None))
    out += [(p.arg, _KINDS.KEYWORD_ONLY, d) for p, d in zip(a.kwonlyargs, a.kw_defaults)]
    if a.kwarg:
        out.append((a.kwarg.arg, _KINDS.VAR_KEYWORD, None))
    if drop_first:
        out = out[1:]
    return out


def _runtime_params(obj, drop_first: bool):
    params = list(inspect.signature(obj).parameters.values())
    if drop_first:
        params = params[1:]
    return params


def _signature_cases():
    for name, fn in STUB_FUNCTIONS.items():
        yield pytest.param(fn, getattr(_core, name), False, id=name)
    for cname, cls in STUB_CLASSES.items():
        runtime_cls = getattr(_core, cname)
        for mname, sub in _members(cls).items():
            if not isinstance(sub, ast.FunctionDef) or "property" in _decorators(sub):
                continue
            if mname == "__new__":
                # The class's own text signature is the constructor's (without cls).
                yield pytest.param(sub, runtime_cls, "cls", id=f"{cname}.{mname}")
            else:
                attr = getattr(runtime_cls, mname)
                yield pytest.param(sub, attr, True, id=f"{cname}.{mname}")


def _same_kind(stub_kind, runtime_kind, is_dunder):
    if stub_kind == runtime_kind:
        return True
    # Slot wrappers such as ``__len__(self, /)`` are positional-only at runtime; a stub's
    # ``def __len__(self)`` says the same to a type checker (dunders are called by syntax).
    return (
        is_dunder
        and runtime_kind == _KINDS.POSITIONAL_ONLY
        and stub_kind == _KINDS.POSITIONAL_OR_KEYWORD
    )


@pytest.mark.parametrize(("stub", "runtime", "bound"), list(_signature_cases()))
def test_parameters_match(stub, runtime, bound):
    is_dunder = stub.name.startswith("__")
    stub_params = _stub_params(stub, drop_first=bound in (True, "cls"))
    runtime_params = _runtime_params(runtime, drop_first=bound is True)
    assert [p[0] for p in stub_params] == [p.name for p in runtime_params]
    for (name, kind, default), rp in zip(stub_params, runtime_params):
        assert _same_kind(kind, rp.kind, is_dunder), (name, kind, rp.kind)
        assert (default is None) == (rp.default is _KINDS.empty), f"{name}: default"
        if default is None:
            continue
        stub_default = ast.literal_eval(default)
        # ``...`` (either side) is an unknown default; otherwise they must agree.
        if stub_default is not Ellipsis and rp.default is not Ellipsis:
            assert stub_default == rp.default and type(stub_default) is type(rp.default), name


def test_constructor_is_keyword_only_after_the_start():
    params = inspect.signature(_core.TopoSlam).parameters
    positional = [n for n, p in params.items() if p.kind == _KINDS.POSITIONAL_OR_KEYWORD]
    assert positional == ["initial_degree", "initial_vertex_measurement"]
    assert all(p.kind == _KINDS.KEYWORD_ONLY for n, p in params.items() if n not in positional)


# --------------------------------------------------------------------------------------
# Annotated return types against real values
# --------------------------------------------------------------------------------------


def _conforms(value, ann: ast.expr) -> bool:  # noqa: C901 - one case per annotation form
    """Whether ``value`` is an instance of the stub annotation ``ann`` (the forms used)."""
    if isinstance(ann, ast.Constant) and ann.value is None:
        return value is None
    if isinstance(ann, ast.BinOp) and isinstance(ann.op, ast.BitOr):
        return _conforms(value, ann.left) or _conforms(value, ann.right)
    if isinstance(ann, ast.Name):
        simple = {"int": int, "float": float, "bool": bool, "str": str}
        if ann.id in simple:
            t = simple[ann.id]
            if t is int and isinstance(value, bool):
                return False
            return type(value) is t
        if ann.id in ALIASES:
            return _conforms(value, ALIASES[ann.id])
        if ann.id in TYPED_DICTS:
            fields = _typed_dict_fields(ann.id)
            return (
                type(value) is dict
                and set(value) == set(fields)
                and all(_conforms(value[k], fields[k]) for k in fields)
            )
        return isinstance(value, getattr(_core, ann.id))
    if isinstance(ann, ast.Subscript):
        head = ast.unparse(ann.value)
        args = ann.slice.elts if isinstance(ann.slice, ast.Tuple) else [ann.slice]
        if head == "nx.MultiGraph":
            return type(value) is nx.MultiGraph and all(_conforms(n, args[0]) for n in value)
        if head == "Literal":
            return any(type(value) is type(a.value) and value == a.value for a in args)
        if head == "NDArray":
            dtype = getattr(np, ast.unparse(args[0]).removeprefix("np."))
            return isinstance(value, np.ndarray) and value.dtype == dtype
        if head == "list":
            return type(value) is list and all(_conforms(v, args[0]) for v in value)
        if head == "dict":
            return type(value) is dict and all(
                _conforms(k, args[0]) and _conforms(v, args[1]) for k, v in value.items()
            )
        if head == "tuple":
            if type(value) is not tuple:
                return False
            if len(args) == 2 and isinstance(args[1], ast.Constant) and args[1].value is ...:
                return all(_conforms(v, args[0]) for v in value)
            return len(value) == len(args) and all(map(_conforms, value, args))
    raise AssertionError(f"annotation form not handled: {ast.unparse(ann)}")


def _typed_dict_fields(name: str) -> dict[str, ast.expr]:
    """Annotations of a stub TypedDict's keys, inherited ones first."""
    node = TYPED_DICTS[name]
    fields: dict[str, ast.expr] = {}
    for base in node.bases:
        if ast.unparse(base) in TYPED_DICTS:
            fields.update(_typed_dict_fields(ast.unparse(base)))
    for sub in node.body:
        if isinstance(sub, ast.AnnAssign) and isinstance(sub.target, ast.Name):
            fields[sub.target.id] = sub.annotation
    return fields


def _returns(cls_name: str, member: str) -> ast.expr:
    node = _members(STUB_CLASSES[cls_name])[member]
    assert isinstance(node, ast.FunctionDef) and node.returns is not None
    return node.returns


@pytest.fixture(scope="module")
def slam():
    s = _core.TopoSlam(
        3,
        [1.0, 2.0],
        edge_noise=0.04,
        vertex_noise=[0.04, 0.09],
        gate=None,
        posterior_threshold=0.0,
    )
    s.run([0, 1, 1, 2], [3, 3, 1, 3], [1.0, 2.0, 1.0, 2.0], [[1.0, 2.0]] * 4)
    return s


def _no_arg_members(cls_name: str):
    for member, node in _members(STUB_CLASSES[cls_name]).items():
        if not isinstance(node, ast.FunctionDef) or member.startswith("__"):
            continue
        a = node.args
        bound = 0 if "staticmethod" in _decorators(node) else 1  # self
        required = len(a.posonlyargs) + len(a.args) - len(a.defaults) - bound
        if required == 0 and all(d is not None for d in a.kw_defaults):
            yield member


def test_every_return_annotation_is_checked_somewhere():
    # Members that need arguments are checked by hand below; all others generically. A new
    # method with required arguments must get its own value check.
    needs_arguments = set()
    for cname, cls in STUB_CLASSES.items():
        for member, node in _members(cls).items():
            if isinstance(node, ast.FunctionDef) and not member.startswith("__"):
                if member not in set(_no_arg_members(cname)):
                    needs_arguments.add((cname, member))
    assert needs_arguments == {
        ("TopoSlam", "step"),
        ("TopoSlam", "run"),
        ("TopoSlam", "save"),
        ("TopoSlam", "load"),
        ("TopoSlam", "_from_checkpoint"),
    }
    assert set(STUB_FUNCTIONS) == {"genus", "is_planar"}


@pytest.mark.parametrize("member", list(_no_arg_members("TopoSlam")))
def test_tracker_values_conform(slam, member):
    value = getattr(slam, member)
    if callable(value):
        value = value()
    assert _conforms(value, _returns("TopoSlam", member)), (member, value)


def test_tracker_values_conform_before_the_first_step():
    # edge_dim is None until the first step fixes it (scalar edge noise).
    s = _core.TopoSlam(2, 1.0, edge_noise=1.0, vertex_noise=1.0)
    for member in _no_arg_members("TopoSlam"):
        value = getattr(s, member)
        value = value() if callable(value) else value
        assert _conforms(value, _returns("TopoSlam", member)), (member, value)
    assert s.edge_dim is None


def test_checkpoint_values_conform(slam, tmp_path):
    path = tmp_path / "t.topo"
    assert _conforms(slam.save(path), _returns("TopoSlam", "save"))
    assert _conforms(_core.TopoSlam.load(path), _returns("TopoSlam", "load"))
    restored = _core.TopoSlam._from_checkpoint(path.read_bytes())
    assert _conforms(restored, _returns("TopoSlam", "_from_checkpoint"))


def test_step_and_run_values_conform():
    s = _core.TopoSlam(2, 1.0, edge_noise=1.0, vertex_noise=1.0)
    assert _conforms(s.step(0, 2, 1.0, 1.0), _returns("TopoSlam", "step"))
    assert _conforms(s.run([1], [2], [1.0], [1.0]), _returns("TopoSlam", "run"))
    assert _conforms(s.run([], [], [], []), _returns("TopoSlam", "run"))


@pytest.mark.parametrize("cls_name", ["Hypothesis", "StepReport"])
def test_snapshot_values_conform(slam, cls_name):
    if cls_name == "Hypothesis":
        objects = slam.hypotheses()
        assert len(objects) > 1
    else:
        s = _core.TopoSlam(2, 1.0, edge_noise=1.0, vertex_noise=1.0, posterior_threshold=0.0)
        objects = s.run([0, 1, 0], [2, 2, 2], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0])
    for obj in objects:
        for member in _no_arg_members(cls_name):
            value = getattr(obj, member)
            value = value() if callable(value) else value
            assert _conforms(value, _returns(cls_name, member)), (member, value)


def test_module_functions_conform(slam):
    for h in slam.hypotheses(top=5):
        for name in ("genus", "is_planar"):
            value = getattr(_core, name)(h.slots)
            assert _conforms(value, STUB_FUNCTIONS[name].returns), (name, value)


def test_stub_is_valid_python_syntax_for_the_oldest_supported_version():
    # Stubs are never executed, but they must parse with the grammar of every Python the
    # package supports (requires-python >= 3.9): no match statements, no PEP 695 syntax.
    source = STUB.read_text()
    ast.parse(source, feature_version=(3, 9))

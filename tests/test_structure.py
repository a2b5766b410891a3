"""Structure checks over the source (ast): no import cycle among the modules' top-level imports.

`from package import module` counts as importing the module (the package's __init__ may import
its own modules without that being a cycle). Imports inside functions are not counted: two
function-level cycles remain (reference.beams <-> reference.chains, report <-> sweep; #24)."""
import ast

from tests.conftest import ROOT


def _modules():
    out = {}
    for top in ("harness", "tsm_gl"):
        for p in (ROOT / top).rglob("*.py"):
            parts = p.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = p
    return out


def _top_level_imports(path, mods):
    found = set()
    for n in ast.parse(path.read_text()).body:
        if isinstance(n, ast.Import):
            found |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            subs = {f"{n.module}.{a.name}" for a in n.names} & set(mods)
            found |= subs if subs else {n.module}
    return {m for m in found if m in mods}


def _cycles(graph: dict) -> list:
    state, cycle = {}, []

    def visit(v, stack):
        state[v] = 1
        for w in graph[v]:
            if state.get(w) == 1:
                cycle.append(stack[stack.index(w):] + [w])
            elif w not in state:
                visit(w, stack + [w])
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v, [v])
    return cycle


def test_no_import_cycle_among_top_level_imports():
    mods = _modules()
    cycles = _cycles({m: _top_level_imports(p, mods) - {m} for m, p in mods.items()})
    assert not cycles, f"import cycles: {cycles[:3]}"


def test_the_check_finds_a_cycle(tmp_path):
    """The check itself: two modules importing each other, through `import` and `from ... import`,
    are found; a chain without a loop is not."""
    a, b, c = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "c.py"
    a.write_text("import b\n")
    b.write_text("from a import x\n")
    c.write_text("import a\n")
    mods = {"a": a, "b": b, "c": c}
    graph = {m: _top_level_imports(p, mods) for m, p in mods.items()}
    assert graph == {"a": {"b"}, "b": {"a"}, "c": {"a"}}
    assert _cycles(graph) and set(_cycles(graph)[0]) == {"a", "b"}
    assert _cycles({"c": {"a"}, "a": set()}) == []


def test_a_compare_run_reads_and_hashes_each_mesh_once(tmp_path, gl, monkeypatch):
    """#24: the walk from compare to its records reads the mesh file once and hashes it once, for
    every material and method (a Case is built per scene x material in `plan`; the geometry is
    shared by the object and camera it comes from)."""
    import trimesh

    from harness import compare, meshes, spec
    from tests.conftest import ROOT  # noqa: F401

    mesh = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=1.0).export(mesh)
    (tmp_path / "ball.toml").write_text(
        '[object]\nmesh = "ball.ply"\nsize_mm = 10.0\n[material]\npreset = "Skin1"\n'
        '[camera]\nresolution = [16, 16]\n')
    loads = []
    real_load = meshes.load_file
    monkeypatch.setattr(meshes, "load_file", lambda p: loads.append(p) or real_load(p))
    before = spec._file_sha256.cache_info().misses
    res = compare.run([str(tmp_path / "ball.toml")], ["paper", "fastest"], ["Skin1", "Marble"], "dipole", None,
                      dipole_samples=300, progress=False, log=lambda *a: None)
    assert len(res.records) == 4 and not res.failures
    assert len(loads) == 1, loads
    assert spec._file_sha256.cache_info().misses - before == 1
    assert len({r["scene_hash"] for r in res.records}) == 2     # one per material


def test_the_record_schema_is_generated_from_the_record_model():
    """harness/schemas/report.schema.json's records are `harness.records.Record`'s schema: change
    the model, then regenerate the file with `report.generated_report_schema()`."""
    import json

    from harness import report

    assert report.report_schema() == json.loads(json.dumps(report.generated_report_schema())), (
        "report.schema.json is stale: write json.dumps(report.generated_report_schema(), indent=2) to it")


def test_a_record_missing_a_required_field_is_refused():
    import pytest

    from harness import records, report
    from harness.errors import HarnessError

    rec = {k: None for k in records.record_schema()["required"]}
    rec.update(scene="s", material="m", variant="v", reference="mitsuba", regime="smooth_dielectric",
               signed_rel_error=[0.0, 0.0, 0.0])
    report.validate_records([rec])
    del rec["flip"]
    with pytest.raises(HarnessError, match="flip"):
        report.validate_records([rec])

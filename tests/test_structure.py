"""Structure checks over the source (ast): no import cycle among the modules, counting every
import (inside functions too: a local import that closes a loop is a circle all the same), and no
import, at any level, that points up the layers.

`from package import module` counts as importing the module (the package's __init__ may import
its own modules without that being a cycle). The layers, bottom to top, are harness's folders
(LAYERS); `tsm_gl` sits on the methods layer. A module may import its own layer and the ones
below it, never one above."""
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


LAYERS = ["core", "physics", "scene", "reference", "methods", "evaluate", "present", "pipeline", "cli"]


def _layer(module: str) -> int | None:
    """The layer index of a module (None for the package's own __init__ and __main__)."""
    parts = module.split(".")
    if parts[0] == "tsm_gl":
        return LAYERS.index("methods")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def _all_imports(path, mods):
    """(line, module) for every import of a project module in the file, inside functions too."""
    found = []
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.Import):
            found += [(n.lineno, a.name) for a in n.names]
        elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
            subs = [f"{n.module}.{a.name}" for a in n.names if f"{n.module}.{a.name}" in mods]
            found += [(n.lineno, m) for m in (subs or [n.module])]
    return [(line, m) for line, m in found if m.split(".")[0] in ("harness", "tsm_gl")]


def _upward_imports(mods, root=ROOT) -> list[str]:
    out = []
    for m, p in sorted(mods.items()):
        here = _layer(m)
        for line, target in _all_imports(p, mods):
            there = _layer(target)
            if here is not None and (there is None and target != "harness" or there is not None and there > here):
                out.append(f"{p.relative_to(root)}:{line}: {m} ({LAYERS[here]}) imports {target} "
                           f"({LAYERS[there] if there is not None else 'not in a layer'})")
    return out


def test_every_module_is_in_a_layer():
    loose = [m for m in _modules() if _layer(m) is None and m not in ("harness", "harness.__main__")]
    assert not loose, f"modules outside the layer folders {LAYERS}: {loose}"


def test_no_import_points_up_the_layers():
    up = _upward_imports(_modules())
    assert not up, "imports that point up:\n" + "\n".join(up)


def test_the_layer_check_finds_an_upward_import(tmp_path):
    """The check itself: a core module importing the pipeline is found, the reverse is not."""
    (tmp_path / "low.py").write_text("from harness.pipeline import compare\n")
    (tmp_path / "high.py").write_text("def f():\n    from harness.core import images\n")
    (tmp_path / "empty.py").write_text("")
    mods = {"harness.core.low": tmp_path / "low.py", "harness.pipeline.high": tmp_path / "high.py",
            "harness.pipeline.compare": tmp_path / "empty.py", "harness.core.images": tmp_path / "empty.py"}
    up = _upward_imports(mods, root=tmp_path)
    assert len(up) == 1 and "harness.core.low (core) imports harness.pipeline.compare (pipeline)" in up[0]


def _import_graph(mods) -> dict:
    """module -> the project modules it imports anywhere in its file."""
    return {m: {t for _, t in _all_imports(p, mods) if t in mods} - {m} for m, p in mods.items()}


def test_no_import_cycle_at_all():
    mods = _modules()
    cycles = _cycles(_import_graph(mods))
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
    # a loop closed by an import inside a function is found too
    a.write_text("import harness.b\n")
    b.write_text("def f():\n    from harness import a\n")
    local = {"harness.a": a, "harness.b": b}
    assert set(_cycles(_import_graph(local))[0]) == {"harness.a", "harness.b"}
    assert not _cycles({m: _top_level_imports(p, local) - {m} for m, p in local.items()})


def test_a_compare_run_reads_and_hashes_each_mesh_once(tmp_path, gl, monkeypatch):
    """The walk from compare to its records reads the mesh file once and hashes it once, for
    every material and method (a Case is built per scene x material in `plan`; the geometry is
    shared by the object and camera it comes from)."""
    import trimesh

    from harness.pipeline import compare
    from harness.scene import case, meshes

    mesh = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=1.0).export(mesh)
    (tmp_path / "ball.toml").write_text(
        '[object]\nmesh = "ball.ply"\nsize_mm = 10.0\n[material]\npreset = "Skin1"\n'
        '[camera]\nresolution = [16, 16]\n')
    loads = []
    real_load = meshes.load_file
    monkeypatch.setattr(meshes, "load_file", lambda p: loads.append(p) or real_load(p))
    before = case._file_sha256.cache_info().misses
    res = compare.run([str(tmp_path / "ball.toml")], ["paper", "fastest"], ["Skin1", "Marble"], compare.Options(
        "dipole", dipole_samples=300, progress=False, log=lambda *a: None))
    assert len(res.records) == 4 and not res.failures
    assert len(loads) == 1, loads
    assert case._file_sha256.cache_info().misses - before == 1
    assert len({r["scene_hash"] for r in res.records}) == 2     # one per material


def test_a_compare_run_reads_each_reference_once(tmp_path, gl, monkeypatch):
    """One `compare` reads each stored reference once however many steps ask for it (the plan's
    estimate, the check of what to render, the case's references, its profile ladder, each
    method's own model): the second run over a cached path-traced reference opens every entry
    file once."""
    import collections

    from harness.core import cache
    from harness.pipeline import compare
    from harness.reference.mitsuba import Budget
    from harness.reference.store import ReferenceStore

    (tmp_path / "s.toml").write_text('[object]\nprimitive = "sphere"\nsize_mm = 10.0\n[material]\npreset = "Skin1"\n'
                                     '[camera]\nresolution = [16, 16]\n')
    opts = compare.Options("mitsuba", budget=Budget(spp=32, spp_per_pass=16), dipole_samples=300, progress=False,
                           log=lambda *a: None, store=ReferenceStore(tmp_path / "cache"))
    compare.run([str(tmp_path / "s.toml")], ["paper", "fastest"], None, opts)      # renders and stores them
    opened = collections.Counter()
    real = cache.np.load
    monkeypatch.setattr(cache.np, "load", lambda f, **kw: opened.update(["entry"]) or real(f, **kw))
    reads = collections.Counter()
    real_load = cache.load
    monkeypatch.setattr(cache, "load", lambda key, root=None, shapes=None: (
        reads.update([key]) if root is not None and (root / f"{key}.npz").exists() else None) or real_load(key, root, shapes))
    res = compare.run([str(tmp_path / "s.toml")], ["paper", "fastest"], None, opts)
    assert len(res.records) == 2 and not res.failures and res.records[0]["reference"] == "mitsuba"
    assert reads and max(reads.values()) == 1, reads
    assert opened["entry"] == len(reads)      # no entry file opened behind the store's back


def test_the_record_schema_is_generated_from_the_record_model():
    """harness/schemas/report.schema.json's records are `harness.evaluate.records.Record`'s schema: change
    the model, then regenerate the file with `report.generated_report_schema()`."""
    import json

    from harness.pipeline import report

    assert report.report_schema() == json.loads(json.dumps(report.generated_report_schema())), (
        "report.schema.json is stale: write json.dumps(report.generated_report_schema(), indent=2) to it")


def test_a_record_missing_a_required_field_is_refused():
    import pytest

    from harness.core.errors import HarnessError
    from harness.evaluate import records
    from harness.pipeline import report

    rec = {k: None for k in records.record_schema()["required"]}
    rec.update(scene="s", material="m", variant="v", reference="mitsuba", regime="smooth_dielectric",
               signed_rel_error=[0.0, 0.0, 0.0])
    report.validate_records([rec])
    del rec["flip"]
    with pytest.raises(HarnessError, match="flip"):
        report.validate_records([rec])


def test_the_readme_table_names_every_module_in_its_layer():
    """README "Where things live" matches the folders: every module of harness/ and tsm_gl/ is in
    the table, on a row of its own layer (a bare name in a row is relative to the row's previous
    path)."""
    import re
    from pathlib import Path

    text = (ROOT / "README.md").read_text()
    table = text[text.index("## Where things live"):].split("\n## ")[0]
    named = {}
    for row in table.splitlines():
        cells = [c.strip() for c in row.strip().strip("|").split("|")]
        if len(cells) != 3 or cells[0] not in LAYERS:
            continue
        base = None
        for name in re.findall(r"`([A-Za-z0-9_./-]+\.py)`", cells[2]):
            if "/" in name:
                base = Path(name).parent
            if base is not None:
                named[str(base / Path(name).name) if "/" not in name else name] = cells[0]
        for folder in re.findall(r"`([A-Za-z0-9_/-]+/)`", cells[2]):
            for p in (ROOT / folder).glob("*.py"):
                named[str(p.relative_to(ROOT))] = cells[0]
    problems = []
    for m, p in _modules().items():
        rel = str(p.relative_to(ROOT))
        if p.name in ("__init__.py", "__main__.py") and rel not in named:
            continue
        if rel not in named:
            problems.append(f"{rel}: not in the README table")
        elif named[rel] != LAYERS[_layer(m)]:
            problems.append(f"{rel}: on a {named[rel]} row, but it is in the {LAYERS[_layer(m)]} layer")
    assert not problems, "\n".join(problems)


MAX_FUNCTION_LINES = 60


def _long_functions(path) -> list[str]:
    """Functions longer than MAX_FUNCTION_LINES, kernel loops included (a Dr.Jit symbolic loop is
    a body over named helpers, each under the limit)."""
    out = []
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
            length = n.end_lineno - n.lineno + 1
            if length > MAX_FUNCTION_LINES:
                out.append(f"{path.name}:{n.lineno}: {n.name} is {length} lines")
    return out


def test_no_function_is_longer_than_60_lines_anywhere():
    long = [x for p in _modules().values() for x in _long_functions(p)]
    assert not long, "split these:\n" + "\n".join(long)


def test_the_length_check_finds_a_long_function(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(70))
    short = "\n".join(f"    x{i} = {i}" for i in range(50))
    (tmp_path / "m.py").write_text(f"def long():\n{body}\n\n\n# kernel loop: no exemption\ndef loop():\n{body}\n\n\n"
                                   f"def fine():\n{short}\n")
    assert _long_functions(tmp_path / "m.py") == ["m.py:1: long is 71 lines", "m.py:75: loop is 71 lines"]


def test_the_page_takes_record_column_titles_from_the_model():
    """The report page's record tables name their columns through `th(field)` (the Record
    model's title, its description as the tooltip), not by hand: no header cell of the
    template spells a Record field's title."""
    from harness.evaluate import records
    from harness.pipeline import pages

    cell = pages.column_header("noise_floor_flip")
    assert "FLIP floor" in cell and records.Record.model_fields["noise_floor_flip"].description[:20] in cell
    template = (ROOT / "harness" / "present" / "templates" / "report.html").read_text()
    spelled = [t for t in records.column_titles().values() if f"<th>{t}</th>" in template]
    assert not spelled, f"header cells written by hand for Record fields: {spelled}"
    assert template.count("th(") >= 4


def test_a_reference_sidecar_missing_a_field_is_refused_naming_it():
    """References carry a typed sidecar (harness/reference/sidecar.py); every committed one
    validates, and one without its sample count is refused, naming the field and the fix."""
    import json

    import numpy as np
    import pytest

    from harness.core.errors import HarnessError
    from harness.reference import sidecar
    from harness.reference.accumulate import Reference

    committed = sorted((ROOT / "scenes" / "references").glob("*.json"))
    assert committed
    for p in committed:
        sidecar.checked(json.loads(p.read_text()))
    good = json.loads(committed[0].read_text())
    img = np.zeros((2, 2, 3), np.float32)
    Reference(img, img, (img, img), dict(good))
    bad = {k: v for k, v in good.items() if k != "spp"}
    with pytest.raises(HarnessError, match=r"spp.*render it again"):
        Reference(img, img, (img, img), bad)


MAX_PARAMETERS = 8


def _is_cli_command(n) -> bool:
    """A click command function (decorated with @<group>.command or @click.option): its
    parameters are the command's options, one each, by design."""
    for d in n.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if isinstance(f, ast.Attribute) and f.attr in ("command", "option", "argument"):
            return True
    return False


def _long_parameter_lists(path) -> list[str]:
    out = []
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and not _is_cli_command(n):
            params = len(n.args.posonlyargs) + len(n.args.args) + len(n.args.kwonlyargs)
            if params > MAX_PARAMETERS:
                out.append(f"{path.name}:{n.lineno}: {n.name} takes {params} parameters")
    return out


def test_no_function_takes_more_than_8_parameters_but_cli_commands():
    """State and options travel as named dataclasses (compare.Options, report.Gating,
    dipole.GatherPlan, cone_check.ConeSetup, lut.LutLayout, ...), not as long parameter lists."""
    long = [x for p in _modules().values() for x in _long_parameter_lists(p)]
    assert not long, "\n".join(long)


def test_the_parameter_check_finds_a_long_list_and_spares_a_command(tmp_path):
    (tmp_path / "m.py").write_text("def f(a, b, c, d, e, f, g, h, i):\n    pass\n\n\n"
                                   "@main.command()\n@click.option('--x')\ndef cmd(a, b, c, d, e, f, g, h, i):\n    pass\n")
    assert _long_parameter_lists(tmp_path / "m.py") == ["m.py:1: f takes 9 parameters"]


def test_no_module_is_longer_than_500_lines():
    long = [f"{p.relative_to(ROOT)}: {n} lines" for p in _modules().values()
            if (n := len(p.read_text().splitlines())) > 500]
    assert not long, "\n".join(long)


def test_tests_are_laid_out_like_the_code():
    """A module's tests are found by path: tests/<layer>/test_*.py, one folder per layer of
    harness/ (tsm_gl's under methods); only this whole-project check sits at the top. Basenames
    are unique (pytest imports test files by basename)."""
    misplaced = [str(p.relative_to(ROOT)) for p in (ROOT / "tests").rglob("test_*.py")
                 if p.parent.name not in LAYERS and p.name != "test_structure.py"]
    assert not misplaced, f"test files outside tests/<layer>/: {misplaced}"
    names = [p.name for p in (ROOT / "tests").rglob("test_*.py")]
    assert len(names) == len(set(names)), "two test files share a basename"


def test_no_comment_or_doc_cites_what_a_clone_does_not_have():
    """A clone has neither the design notes the project was built from nor its issue tracker:
    no source, test, scene or doc names them (what the code relies on is written into its own
    docstrings and README)."""
    import re
    from pathlib import Path

    pattern = re.compile(r"DESIGN\.md|STYLE\.md|\.\./shared|\bissues? #?\d+|(?<![\w&])#\d{2}\b")
    roots = [ROOT / "harness", ROOT / "tsm_gl", ROOT / "tests", ROOT / "scenes"]
    files = [p for r in roots for p in r.rglob("*") if p.suffix in (".py", ".toml", ".md", ".glsl", ".html", ".js")]
    files += [ROOT / "README.md", ROOT / "BENCHMARKS.md"]
    bad = []
    for p in files:
        if p.resolve() == Path(__file__).resolve():
            continue
        for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if pattern.search(line):
                bad.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}")
    assert not bad, "\n".join(bad[:30])

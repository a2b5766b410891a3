"""CSV beside every JSON: compare --csv and OUT/records.csv hold the same records as the JSON
(one row each, nested fields as table.key, channels as key.r/.g/.b); history --csv its rows;
history --suite takes a suite file as well as its name."""
import csv
import io
import json

from click.testing import CliRunner

from harness.cli import main
from harness.evaluate import records
from harness.pipeline import history
from harness.scene import spec
from tests.conftest import tiny_sphere


def _rows(text: str) -> list[dict]:
    return list(csv.DictReader(io.StringIO(text)))


def test_flatten_names_nested_tables_and_channels():
    flat = records.flatten({"scene": "s", "signed_rel_error": [0.1, -0.2, None], "validity": {"regime": "thick"},
                            "maps": {"x": "a.exr"}, "frame_ms_all": [1.0, 2.0], "pairs": [[1, 2]]})
    assert flat == {"scene": "s", "signed_rel_error.r": 0.1, "signed_rel_error.g": -0.2, "signed_rel_error.b": None,
                    "validity.regime": "thick", "pairs": "[[1, 2]]"}
    rows = _rows(records.csv_text([{"a": 1.0, "b": float("nan")}, {"a": None, "c": "x"}]))
    assert rows == [{"a": "1.0", "b": "", "c": ""}, {"a": "", "b": "", "c": "x"}]


def test_compare_writes_the_same_records_as_csv_and_json(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text(spec.dump(tiny_sphere("Skin1", 12)))
    out = tmp_path / "o"
    r = CliRunner().invoke(main, ["compare", str(p), "--reference", "dipole", "--variants", "paper,fastest",
                                  "--out", str(out), "--json", str(tmp_path / "r.json"), "--csv", str(tmp_path / "r.csv")])
    assert r.exit_code == 0, r.output
    recs = json.loads((tmp_path / "r.json").read_text())
    rows = _rows((tmp_path / "r.csv").read_text())
    assert [x["variant"] for x in rows] == [x["variant"] for x in recs] == ["paper", "fastest"]
    for row, rec in zip(rows, recs):
        assert float(row["flip"]) == rec["flip"]
        assert float(row["signed_rel_error.g"]) == rec["signed_rel_error"][1]
    assert (out / "records.csv").read_text() == (tmp_path / "r.csv").read_text()


def test_history_csv_and_a_suite_given_as_its_file(tmp_path):
    db = tmp_path / "h.sqlite"
    meta = {"date": "2026-12-01T00:00:00", "versions": {}}
    rec = {"scene": "s", "material": "Skin1", "variant": "paper", "flip": 0.25, "noise_floor_flip": 0.02}
    history.append_run(db, "mini", [rec], meta, accept=False)
    r = CliRunner().invoke(main, ["history", "--db", str(db), "--suite", "suites/mini.toml",
                                  "--csv", str(tmp_path / "h.csv")])
    assert r.exit_code == 0, r.output
    assert "accepted run" not in r.output, "no legend for a mark that is not shown"
    rows = _rows((tmp_path / "h.csv").read_text())
    assert rows == [{"run": "1", "date": "2026-12-01T00:00:00", "suite": "mini", "scene": "s", "material": "Skin1",
                     "variant": "paper", "metric": "flip", "value": "0.25", "noise_floor": "0.02", "accepted": "0"}]

"""The ``zerograsp-reconstruction`` command line: weights specs, config, outputs, one-line errors
(the metrics themselves are exercised by tests/test_train.py on a trained model)."""

import json

import pytest

import zerograsp_env.evaluation.reconstruction as recon
from zerograsp_env.errors import ZeroGraspError

CANNED = {
    "split": "val", "items": 1, "weights": {},
    "methods": {"zerograsp": {"objects": 2, "chamfer_mm": 3.5, "f1": 90.0, "normal_consistency": 80.0},
                "observed_points_only": {"objects": 2, "chamfer_mm": 9.0, "f1": 40.0, "normal_consistency": 50.0}},
    "per_family": {"box": {"zerograsp": {"objects": 2, "chamfer_mm": 3.5, "f1": 90.0, "normal_consistency": 80.0},
                           "observed_points_only": {"objects": 2, "chamfer_mm": 9.0, "f1": 40.0,
                                                    "normal_consistency": 50.0}}},
}


def test_weights_specs_name_each_file():
    assert recon.parse_weights(()) is None
    assert recon.parse_weights(("a=x/one.safetensors", "y/two.safetensors")) == {
        "a": "x/one.safetensors", "two": "y/two.safetensors"}
    with pytest.raises(ZeroGraspError, match="two weights named 'm'"):
        recon.parse_weights(("m=a.safetensors", "b/m.safetensors"))


def test_cli_passes_its_config_and_writes_the_outputs(tmp_path, monkeypatch, capsys):
    seen = []

    def fake_evaluate(data, split, weights, max_items, progress=True):
        seen.append((data, split, weights, max_items, progress))
        return CANNED

    monkeypatch.setattr(recon, "evaluate_reconstruction", fake_evaluate)
    js, md = tmp_path / "r.json", tmp_path / "r.md"
    argv = ["--data", "/zg", "--split", "val", "--weights", "a=x.safetensors", "--weights", "y.safetensors,b=z.st",
            "--max-items", "4", "--json", str(js), "--markdown", str(md), "--quiet"]
    assert recon.main(argv) == 0
    assert seen == [("/zg", "val", {"a": "x.safetensors", "y": "y.safetensors", "b": "z.st"}, 4, False)]
    table = capsys.readouterr().out
    assert "| zerograsp | 2 | 3.50 | 90.00 | 80.00 |" in table
    assert md.read_text() == table.rstrip("\n") + "\n"
    assert json.loads(js.read_text()) == CANNED


@pytest.mark.parametrize("argv, message", [
    ([], "--data"),
    (["--data", "/zg", "--max-items", "0"], "max_items"),
    (["--data", "/zg", "--max-items", "some"], "--max-items"),
    (["--data", "/zg", "--weights", "name="], "[NAME=]FILE"),
])
def test_bad_arguments_give_one_line_and_exit_2(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(recon, "evaluate_reconstruction", lambda *a, **k: pytest.fail("evaluation started"))
    assert recon.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and message in err[0]

"""Bad input gets a clear error naming the file, the field and the problem."""

import json

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.model.closed_loop import Loop


@pytest.fixture()
def smib_doc():
    return json.loads(ho.cases.model_path("smib").read_text())


def write(tmp_path, doc):
    p = tmp_path / "bad_model.json"
    p.write_text(json.dumps(doc))
    return p


def expect(tmp_path, doc, *needles):
    p = write(tmp_path, doc)
    with pytest.raises(ho.ModelError) as exc:
        ho.cases.load(p)
    msg = str(exc.value)
    assert "bad_model.json" in msg
    for n in needles:
        assert n in msg, msg
    return msg


def test_non_square_A(tmp_path, smib_doc):
    smib_doc["plant"]["A"] = [row[:-1] for row in smib_doc["plant"]["A"]]
    expect(tmp_path, smib_doc, "field 'A'", "square")


def test_mismatched_B(tmp_path, smib_doc):
    smib_doc["plant"]["B"] = smib_doc["plant"]["B"][:-1]
    expect(tmp_path, smib_doc, "field 'B'", "shape")


def test_mismatched_C(tmp_path, smib_doc):
    smib_doc["plant"]["C"] = [row[:-1] for row in smib_doc["plant"]["C"]]
    expect(tmp_path, smib_doc, "field 'C'", "shape")


def test_mismatched_D(tmp_path, smib_doc):
    smib_doc["plant"]["D"] = [[0, 0, 0], [0, 0, 0]]
    expect(tmp_path, smib_doc, "field 'D'", "shape")


@pytest.mark.parametrize("value", ["NaN", "Infinity"])
def test_nan_or_inf(tmp_path, smib_doc, value):
    p = write(tmp_path, smib_doc)
    text = p.read_text().replace("-3.6445", value, 1)
    p.write_text(text)
    with pytest.raises(ho.ModelError, match=r"bad_model.json: field 'A': contains NaN or Inf "
                                            r"\(first at row 1, column 1\)"):
        ho.cases.load(p)


def test_missing_field(tmp_path, smib_doc):
    del smib_doc["plant"]["B"]
    expect(tmp_path, smib_doc, "field 'plant.B'", "missing")


def test_duplicate_signal_name(tmp_path, smib_doc):
    smib_doc["plant"]["outputs"] = ["dVt", "dVt"]
    expect(tmp_path, smib_doc, "output_names", "duplicate signal name 'dVt'")


def test_wrong_number_of_names(tmp_path, smib_doc):
    smib_doc["plant"]["states"] = smib_doc["plant"]["states"][:-1]
    expect(tmp_path, smib_doc, "state_names", "7 names for 8 signals")


def test_loop_naming_a_missing_output(tmp_path, smib_doc):
    loop = smib_doc["loops"][0]
    del loop["measurement"]
    loop["from_output"] = "dOmega"
    expect(tmp_path, smib_doc, "loops[0]", "unknown output 'dOmega'", "dVt, dPelec")


def test_loop_naming_a_missing_input(tmp_path, smib_doc):
    smib_doc["loops"][0]["to_input"] = "dVfield"
    expect(tmp_path, smib_doc, "loops[0]", "unknown input 'dVfield'")


def test_loop_measurement_with_missing_signal(tmp_path, smib_doc):
    smib_doc["loops"][0]["measurement"] = "w1 - y7"
    expect(tmp_path, smib_doc, "loops[0]", "y7 names a missing plant output")


def test_controller_set_missing_a_loop(tmp_path):
    doc = json.loads(ho.cases.model_path("eskom_2pss").read_text())
    del doc["controllers"]["thesis"]["loops"]["pss2"]
    expect(tmp_path, doc, "controllers.thesis", "missing ['pss2']")


def test_invalid_json(tmp_path):
    p = tmp_path / "bad_model.json"
    p.write_text("{not json")
    with pytest.raises(ho.ModelError, match="bad_model.json: not valid JSON"):
        ho.cases.load(p)


def test_unknown_case_lists_known_ones():
    with pytest.raises(ho.ModelError, match="unknown case 'smibb'.*smib, ch3_siso"):
        ho.cases.load("smibb")


def test_ill_posed_loop():
    # P22 = 1 (direct feedthrough u -> y) with a static K = 1: I - P22 K = 0
    gp = ho.GeneralizedPlant(np.array([[-1.0]]), np.array([[1.0, 1.0]]),
                             np.array([[1.0], [1.0]]), np.array([[0.0, 0.0], [0.0, 1.0]]), 1, 1)
    with pytest.raises(ho.IllPosedLoopError, match="ill-posed: I - P22\\(inf\\) K\\(inf\\) is "
                                                   "singular"):
        ho.ClosedLoop(gp, [Loop(("y1",), ("u1",))], [1.0])


def test_unstable_closed_loop_norm_says_so(all_cases):
    c = all_cases["wscc_3m9b"]
    # the conventional PSS with the wrong (positive-feedback) sign is unstable (RECONSTRUCTION.md)
    K = -c.reference("conventional")[0]
    cl = c.closed_loop([K])
    assert not cl.is_stable()
    with pytest.raises(ho.UnstableClosedLoopError, match="closed loop is unstable"):
        cl.hinf_norm(c.channels())
    a = c.analyse([K])
    assert a["stable"] is False and a["hinf_exact"] == float("inf")


def test_unknown_channel_signal(all_cases):
    cl = all_cases["smib"].closed_loop("conventional")
    with pytest.raises(ho.SignalError, match="unknown performance output 'z9'"):
        cl.sigma_max([1.0], (["w1"], ["z9"]))


def test_bad_grid():
    from hinf_opt.model.channels import grid_from_spec

    with pytest.raises(ho.ModelError, match="positive"):
        grid_from_spec([0.0, 1.0])
    with pytest.raises(ho.ModelError, match="strictly increasing"):
        grid_from_spec([2.0, 1.0])


def test_controller_shape_mismatch(all_cases):
    c = all_cases["smib"]
    with pytest.raises(ho.ModelError, match="loop 'pss': controller is 2x1"):
        c.closed_loop([np.ones((2, 1))])


def test_plant_from_and_to_control_round_trip():
    import control

    sys = control.ss([[-1, 0], [1, -2]], [[1], [0]], [[0, 1]], [[0]], states=["a", "b"],
                     inputs=["u"], outputs=["y"])
    p = ho.Plant.from_control(sys)
    assert p.state_names == ("a", "b") and p.input_names == ("u",)
    back = p.to_control()
    assert np.allclose(back.A, sys.A) and back.output_labels == ["y"]
    with pytest.raises(ho.ModelError):
        ho.Plant.from_control(control.ss(sys.A, sys.B, sys.C, sys.D, dt=0.1))


def test_bad_structure_bounds_in_a_model_file(tmp_path, smib_doc):
    smib_doc["problems"]["thesis"]["loops"]["pss"]["structure"]["bounds"]["k"] = [5, 1]
    p = write(tmp_path, smib_doc)
    with pytest.raises(ho.ModelError, match=r"bad_model.json: field "
                                            r"'problems.thesis.loops.pss.structure'"):
        ho.cases.load(p).problem("thesis")


# ----- model files against the schema (hinf_opt/io/schema/model.schema.json) -----------------------

def test_missing_grid_in_a_variant_names_file_and_field(tmp_path, smib_doc):
    del smib_doc["problems"]["thesis"]["grid"]
    expect(tmp_path, smib_doc, "field 'problems.thesis.grid'", "missing")


def test_missing_structure_in_a_variant_names_file_and_field(tmp_path, smib_doc):
    del smib_doc["problems"]["thesis"]["loops"]["pss"]["structure"]
    expect(tmp_path, smib_doc, "field 'problems.thesis.loops.pss.structure'", "missing")


@pytest.mark.parametrize("where", ["A", "x0", "bounds", "grid_n"])
def test_true_is_not_read_as_a_number(tmp_path, smib_doc, where):
    if where == "A":
        smib_doc["plant"]["A"][0][0] = True
        field = "plant.A[0][0]"
    elif where == "x0":
        smib_doc["problems"]["thesis"]["loops"]["pss"]["x0"][1] = True
        field = "problems.thesis.loops.pss.x0[1]"
    elif where == "bounds":
        smib_doc["problems"]["thesis"]["loops"]["pss"]["structure"]["bounds"]["k"] = [0, True]
        field = "problems.thesis.loops.pss.structure.bounds.k[1]"
    else:
        smib_doc["problems"]["thesis"]["grid"] = {"logspace": [0.01, 1.5, True]}
        field = "problems.thesis.grid.logspace[2]"
    expect(tmp_path, smib_doc, f"field '{field}'", "got true")


def test_schema_errors_say_what_was_expected_and_what_was_given(tmp_path, smib_doc):
    smib_doc["loops"][0]["sign"] = 2
    expect(tmp_path, smib_doc, "field 'loops[0].sign'", "expected -1 or 1, got 2")
    smib_doc["loops"][0]["sign"] = -1
    smib_doc["problems"]["thesis"]["grid"] = {"logspace": [1, 2]}
    expect(tmp_path, smib_doc, "field 'problems.thesis.grid.logspace'",
           "expected at least 3 item(s), got 2")
    smib_doc["problems"]["thesis"]["grid"] = {"logspace": [0.01, 1.5, 200]}
    smib_doc["loops"][0]["measurement"] = 5  # every alternative fails here: name them
    expect(tmp_path, smib_doc, "field 'loops[0].measurement'",
           'expected a linear combination such as "w1 - y2", or {signal: coefficient}, got 5')
    smib_doc["loops"][0]["measurement"] = "w1 - y2"
    smib_doc["plant"]["C"] = "C"
    msg = expect(tmp_path, smib_doc, "field 'plant.C'", "expected a list", 'got "C"')
    assert "\n" not in msg


def test_several_problems_are_all_named(tmp_path, smib_doc):
    del smib_doc["name"]
    smib_doc["plant"]["A"][2][1] = "x"
    smib_doc["problems"]["thesis"]["channels"] = []
    expect(tmp_path, smib_doc, "field 'name': missing", "plant.A[2][1]",
                 "problems.thesis.channels: expected at least 1 item")


def test_duplicate_keys_are_an_error(tmp_path, smib_doc):
    p = write(tmp_path, smib_doc)
    p.write_text(p.read_text().replace('"title":', '"name": "other", "title":', 1))
    with pytest.raises(ho.ModelError, match="bad_model.json: not valid JSON \\(duplicate key "
                                            "'name'"):
        ho.cases.load(p)


@pytest.mark.parametrize("content,needle", [
    (b"", "empty"), (b"\xff\xfe{}", "not UTF-8"), (b"[1, 2]", "expected an object"),
    (b"{\"name\": \"x\"", "not valid JSON"), (b"[" * 100000, "not valid JSON")])
def test_unreadable_model_files(tmp_path, content, needle):
    p = tmp_path / "bad_model.json"
    p.write_bytes(content)
    with pytest.raises(ho.ModelError, match=needle) as exc:
        ho.cases.load(p)
    assert "bad_model.json" in str(exc.value)


def test_a_folder_named_like_a_case_does_not_hijack_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smib").mkdir()
    (tmp_path / "wscc_3m9b").write_text("not a model")
    assert ho.cases.load("smib").name == "smib"
    assert ho.cases.model_path("wscc_3m9b") == ho.cases._models_dir() / "wscc_3m9b.json"
    # a PATH has a .json suffix or a separator; a folder given as a path is a clear error
    (tmp_path / "d.json").mkdir()
    with pytest.raises(ho.ModelError, match="d.json: is a folder"):
        ho.cases.load("d.json")
    with pytest.raises(ho.ModelError, match="smib: is a folder"):
        ho.cases.load("./smib")
    with pytest.raises(ho.ModelError, match="nope.json: no such model file"):
        ho.cases.load("nope.json")
    with pytest.raises(ho.ModelError, match="unknown case 'my_model'.*ending in .json"):
        ho.cases.load("my_model")


def test_a_case_is_named_by_a_string_or_a_path():
    with pytest.raises(ho.ModelError, match="named by a string or a path, got 3"):
        ho.cases.load(3)


def test_every_shipped_model_conforms_to_the_schema(all_cases):
    from hinf_opt.io.validation import schema, validate_document

    for name in ho.cases.names():
        doc = json.loads(ho.cases.model_path(name).read_text())
        validate_document(doc, "model", name)  # raises if not
    assert schema("model")["$id"] == "hinf_opt.model/1"


def test_schemas_are_valid_and_ship_as_package_data():
    import jsonschema
    from importlib import resources

    for name in ("model", "result"):
        f = resources.files("hinf_opt.io").joinpath("schema", f"{name}.schema.json")
        s = json.loads(f.read_text())
        jsonschema.Draft202012Validator.check_schema(s)
    import tomllib
    from pathlib import Path

    pp = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert "*.json" in pp["tool"]["setuptools"]["package-data"]["hinf_opt.io.schema"]
    assert any(d.startswith("jsonschema") for d in pp["project"]["dependencies"])


# ----- result files (hinf_opt/io/schema/result.schema.json) ------------------------------------------

@pytest.fixture(scope="module")
def result_text():
    from hinf_opt.solvers import PBIL

    p = ho.cases.load("smib").problem("thesis")
    return PBIL(population=6, generations=2, seed=0, progress=False).solve(p).to_json()


@pytest.mark.parametrize("cut", [0.5, 0.99])
def test_truncated_result_file_is_a_clear_error(tmp_path, result_text, cut):
    p = tmp_path / "r.json"
    p.write_text(result_text[: int(len(result_text) * cut)])
    with pytest.raises(ho.ModelError, match=r"r.json: not valid JSON \(.* at line \d+ column"):
        ho.result.Result.load(p)


@pytest.mark.parametrize("edit,needle", [
    (lambda d: d.pop("theta"), "field 'theta': missing"),
    (lambda d: d.update(objective="small"), "field 'objective': expected"),
    (lambda d: d.update(feasible=1), "field 'feasible': expected true or false, got 1"),
    (lambda d: d.update(evaluations=-1), "field 'evaluations': expected a value >= 0"),
    (lambda d: d.update(format="hinf_opt.result/9"), "field 'format': expected"),
    (lambda d: d.update(names=d["names"][:-1]), "field 'theta': 4 names for 5 parameters"),
    (lambda d: d.update(checkpoint={"kind": "sqp"}), "field 'checkpoint.kind'"),
])
def test_corrupted_result_file_names_the_field(tmp_path, result_text, edit, needle):
    d = json.loads(result_text)
    edit(d)
    p = tmp_path / "r.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ho.ModelError, match="r.json: " + needle.replace("(", "\\(")):
        ho.result.Result.load(p)


def test_result_file_of_an_older_version_without_the_marker_still_loads(tmp_path, result_text):
    d = json.loads(result_text)
    del d["format"], d["checkpoint"]
    p = tmp_path / "old.json"
    p.write_text(json.dumps(d))
    assert ho.result.Result.load(p).theta == json.loads(result_text)["theta"]

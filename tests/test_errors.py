"""Bad input gets a clear error naming the file, the field and the problem."""

import json

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.closed_loop import Loop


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
    from hinf_opt.analysis import grid_from_spec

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

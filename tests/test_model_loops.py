"""How a model file wires a controller loop: ``from_output`` with ``sign`` (u += sign K y) or a
``measurement``; given together they must agree, and a contradiction is an error.

Independent reference: the plant's own matrices from the JSON file.  The generalised plant is
augw's (e = w - y, y = G u), so the measurement a loop feeds its controller must have the
frequency response ``sign * (G_k(jw) u - w_k)`` (from ``from_output`` k), or the given
combination of ``G(jw) u`` and ``w``; G is computed here with numpy solves.  Tolerance 1e-10
relative: the same rational function evaluated by two LU solves of well-conditioned (8 states)
systems in double precision.
"""

import copy
import json

import numpy as np
import pytest

import hinf_opt as ho

W = np.array([0.1, 1.0, 7.0, 40.0])


@pytest.fixture()
def smib_doc():
    return json.loads(ho.cases.model_path("smib").read_text())


def load(tmp_path, doc):
    p = tmp_path / "loops_model.json"
    p.write_text(json.dumps(doc))
    return ho.cases.load(p)


def plant_response(doc, w):
    """G(jw) of the JSON plant: (len(w), outputs, inputs)."""
    A, B, C = (np.array(doc["plant"][k], float) for k in "ABC")
    D = np.array(doc["plant"].get("D", np.zeros((C.shape[0], B.shape[1]))), float)
    return np.array([C @ np.linalg.solve(1j * x * np.eye(A.shape[0]) - A, B) + D for x in w])


def measurement_response(case, w):
    """(from w, from u) of the loop's measurement in the generalised plant, per frequency."""
    gp, lp = case.generalized, case.loops[0]
    i = gp.measurement_index(lp.measurements)[0]
    n = gp.A.shape[0]
    fw = np.array([gp.C2[i] @ np.linalg.solve(1j * x * np.eye(n) - gp.A, gp.B1) + gp.D21[i]
                   for x in w])
    fu = np.array([gp.C2[i] @ np.linalg.solve(1j * x * np.eye(n) - gp.A, gp.B2) + gp.D22[i]
                   for x in w])
    return fw, fu


def expected(doc, w, on_y: dict, on_w: dict):
    """Response of sum_k on_y[k] y_k + sum_k on_w[k] w_k with y = G u (1-based k)."""
    G = plant_response(doc, w)
    n_w = G.shape[1]
    fw = np.zeros((len(w), n_w), complex)
    fu = np.zeros((len(w), G.shape[2]), complex)
    for k, c in on_y.items():
        fu += c * G[:, k - 1, :]
    for k, c in on_w.items():
        fw[:, k - 1] += c
    return fw, fu


def assert_wired(case, doc, on_y, on_w):
    fw, fu = measurement_response(case, W)
    ew, eu = expected(doc, W, on_y, on_w)
    scale = np.max(np.abs(eu))
    np.testing.assert_allclose(fw, ew, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fu, eu, rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("sign", [-1, 1])
def test_from_output_and_sign(tmp_path, smib_doc, sign):
    """u += sign K y2: the controller sees sign * (y2 - w2) (sign -1: augw's e2 = w2 - y2)."""
    loop = smib_doc["loops"][0]
    del loop["measurement"]
    loop["sign"] = sign
    assert_wired(load(tmp_path, smib_doc), smib_doc, {2: sign}, {2: -sign})


def test_the_shipped_smib_wiring(smib_doc):
    """The thesis script feeds the PSS w1 - y2 (from_output dPelec = y2, sign -1 agree)."""
    assert_wired(ho.cases.load("smib"), smib_doc, {2: -1}, {1: 1})


@pytest.mark.parametrize("case", ["ch3_siso", "wscc_3m9b", "eskom_2pss", "eskom_pss_gov"])
def test_every_shipped_loop_is_what_its_file_says(case):
    doc = json.loads(ho.cases.model_path(case).read_text())
    c = ho.cases.load(case)
    outputs = doc["plant"]["outputs"]
    for j, spec in enumerate(doc["loops"]):
        one = copy.copy(c)
        one.loops = [c.loops[j]]
        k = outputs.index(spec["from_output"]) + 1
        if "measurement" in spec:
            assert spec["measurement"] == "w1 - y2" and k == 2 and spec["sign"] == -1
            assert_wired(one, doc, {2: -1}, {1: 1})
        else:
            assert_wired(one, doc, {k: spec["sign"]}, {k: -spec["sign"]})


@pytest.mark.parametrize("measurement, extra", [
    ("w1 - y2", {}),
    ("w1 - dPelec", {}),
    ("e2 + w1 - w2", {}),               # e2 = w2 - y2: the same signal, written with e
    ("w1 - y2", {"sign": -1}),
    ({"w1": 1, "y2": -1}, {}),
])
def test_a_measurement_that_agrees_with_from_output(tmp_path, smib_doc, measurement, extra):
    smib_doc["loops"][0].pop("sign")
    smib_doc["loops"][0].update(measurement=measurement, **extra)
    assert_wired(load(tmp_path, smib_doc), smib_doc, {2: -1}, {1: 1})


@pytest.mark.parametrize("change, needles", [
    # before the fix each of these loaded silently as the shipped "w1 - y2"
    ({"sign": 1}, ["'measurement' 'w1 - y2' has -y2", "with sign +1 says +y2"]),
    ({"from_output": "nonexistent"}, ["unknown output 'nonexistent'", "dVt, dPelec"]),
    ({"from_output": "dVt"}, ["has -y2", "'dVt' (y1) with sign -1 says -y1"]),
    ({"measurement": "w1 + y2"}, ["has +y2", "says -y2"]),
    ({"measurement": "w1 - y2 + 0.5 y1"}, ["has +0.5 y1 -y2"]),
    ({"measurement": "w1 - 2 y2"}, ["has -2 y2"]),
    ({"measurement": "w1"}, ["has no plant output"]),
    ({"measurement": "e2 - e1"}, ["has +y1 -y2"]),
])
def test_a_contradiction_is_an_error(tmp_path, smib_doc, change, needles):
    smib_doc["loops"][0].update(change)
    p = tmp_path / "bad_loop.json"
    p.write_text(json.dumps(smib_doc))
    with pytest.raises(ho.ModelError) as exc:
        ho.cases.load(p)
    msg = str(exc.value)
    assert "bad_loop.json: field 'loops[0]" in msg
    for n in needles:
        assert n in msg, msg


def test_sign_without_from_output_is_an_error(tmp_path, smib_doc):
    smib_doc["loops"][0].pop("from_output")  # measurement "w1 - y2" and sign -1 remain
    p = tmp_path / "bad_loop.json"
    p.write_text(json.dumps(smib_doc))
    with pytest.raises(ho.ModelError, match=r"bad_loop.json: field 'loops\[0\].sign': given "
                                            r"without 'from_output'"):
        ho.cases.load(p)
    smib_doc["loops"][0].pop("sign")  # a measurement alone is fine
    assert_wired(load(tmp_path, smib_doc), smib_doc, {2: -1}, {1: 1})

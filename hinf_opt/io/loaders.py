"""Loaders for models made by other tools: PST small-signal models and COMPleib problems.

``load_pst(path)`` reads the ``.mat`` workspace that the Power System Toolbox's small-signal
program ``svm_mgen`` leaves behind (``save file.mat`` after running it) and returns a
`PSTModel`: a `hinf_opt.Plant` plus the machine/state table. ``load_compleib(path)`` reads a
COMPleib problem saved from MATLAB (``[A,B1,B,C1,C,D11,D12,D21] = COMPleib('AC1'); save
ac1.mat A B1 B C1 C D11 D12 D21``) and returns a `hinf_opt.GeneralizedPlant`.

Both read MATLAB v4/v6/v7 files with `scipy.io.loadmat`; v7.3 (HDF5) files are refused with a
message saying to save with ``-v7``. Every problem is a `ModelError` naming the file and the
variable: missing variables, wrong shapes, NaN/Inf, complex or non-numeric data.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import ModelError
from ..model.systems import GeneralizedPlant, Plant

__all__ = ["load_pst", "PSTModel", "load_compleib", "PST_STATE_KINDS"]


# ---------------------------------------------------------------------------------------------
# reading .mat files
# ---------------------------------------------------------------------------------------------


#: the largest .mat file read, and the most bytes its compressed variables may expand to (a
#: few-MB "zlib bomb" would otherwise take GBs of memory); far above any real model
MAX_MAT_BYTES = 256 << 20
MAX_MAT_EXPANDED = 256 << 20
_MI_COMPRESSED = 15


def _mat_expanded_size(data: bytes, src: str, limit: int) -> int:
    """The bytes a MATLAB v5 file's variables take once decompressed, counted without keeping
    them (stops with a `ModelError` past ``limit``)."""
    import struct
    import zlib

    if len(data) < 128 or data[126:128] not in (b"IM", b"MI"):
        return len(data)  # v4 (never compressed) or not a .mat file at all: scipy decides
    end = "<" if data[126:128] == b"IM" else ">"
    pos, total = 128, 0
    while pos + 8 <= len(data):
        mtype, nbytes = struct.unpack(end + "II", data[pos:pos + 8])
        if mtype >> 16:  # a small data element: 4 bytes of data in the tag
            pos += 8
            total += 8
            continue
        pos += 8
        if mtype == _MI_COMPRESSED:
            d = zlib.decompressobj()
            buf = data[pos:pos + nbytes]
            while True:
                try:
                    piece = d.decompress(buf, max(1, min(limit - total + 1, 1 << 22)))
                except zlib.error:
                    return total  # corrupt: scipy says so
                total += len(piece)
                if total > limit:
                    raise ModelError(f"its compressed variables expand to more than {limit} "
                                     "bytes; not a model this loader reads (a damaged or "
                                     "hostile file?)", source=src)
                buf = d.unconsumed_tail
                if not piece and not buf:
                    break
            pos += nbytes
        else:
            total += nbytes
            pos += nbytes + (-nbytes) % 8
    return total


def _read_mat(path, data: bytes | None = None) -> tuple[dict[str, Any], str]:
    import io

    import scipy.io

    from .safeio import InputFileError, read_regular

    src = os.fspath(path)
    if data is None:
        if not os.path.lexists(src):
            raise ModelError("file does not exist", source=src)
        if os.path.isdir(src):
            raise ModelError("is a folder, not a .mat file", source=src)
        try:  # a regular file only (a FIFO or a device is refused without blocking), bounded
            data = read_regular(src, limit=MAX_MAT_BYTES, what=".mat file")
        except InputFileError as exc:
            raise ModelError(exc.reason, source=src) from None
    _mat_expanded_size(data, src, MAX_MAT_EXPANDED)
    try:
        data = scipy.io.loadmat(io.BytesIO(data), squeeze_me=False, struct_as_record=True)
    except NotImplementedError as exc:  # scipy: "Please use HDF reader for matlab v7.3 files"
        raise ModelError(f"MATLAB v7.3 (HDF5) files are not supported ({exc}); save the "
                         "variables with save(..., '-v7')", source=src) from None
    except MemoryError:
        raise ModelError("its variables do not fit in memory; not a model this loader reads",
                         source=src) from None
    except Exception as exc:  # scipy raises ValueError/TypeError/... on files it cannot read
        raise ModelError(f"not a readable MATLAB .mat file ({type(exc).__name__}: {exc})",
                         source=src) from None
    return {k: v for k, v in data.items() if not k.startswith("__")}, src


def _matrix(data: dict, key: str, src: str, *, shape=None, required: bool = True):
    """Variable ``key`` as a finite real 2-D float array (None if absent and not required)."""
    if key not in data:
        if required:
            raise ModelError("variable missing from the file", source=src, field=key)
        return None
    v = data[key]
    if hasattr(v, "toarray"):  # scipy.sparse (MATLAB sparse matrices)
        v = v.toarray()
    v = np.asarray(v)
    if v.dtype.kind not in "biufc":
        raise ModelError(f"is not a numeric matrix (MATLAB class read as {v.dtype})",
                         source=src, field=key)
    if v.dtype.kind == "c":
        if np.any(v.imag != 0):
            bad = np.argwhere(v.imag != 0)[0]
            raise ModelError(f"contains complex entries (first at row {bad[0] + 1}, column "
                             f"{bad[1] + 1 if bad.size > 1 else 1}); a state-space model is "
                             "real", source=src, field=key)
        v = v.real
    v = v.astype(float)
    if v.ndim == 0:
        v = v.reshape(1, 1)
    if v.ndim != 2:
        raise ModelError(f"must be a 2-D matrix, got {v.ndim}-D", source=src, field=key)
    if not np.all(np.isfinite(v)):
        bad = np.argwhere(~np.isfinite(v))[0]
        raise ModelError(f"contains NaN or Inf (first at row {bad[0] + 1}, column "
                         f"{bad[1] + 1})", source=src, field=key)
    if shape is not None:
        want = tuple(v.shape[i] if s is None else s for i, s in enumerate(shape))
        if v.shape != want:
            raise ModelError(f"has shape {v.shape[0]}x{v.shape[1]}, expected "
                             f"{want[0]}x{want[1]}", source=src, field=key)
    return v


# ---------------------------------------------------------------------------------------------
# PST
# ---------------------------------------------------------------------------------------------

#: state-type codes of column 2 of PST's ``mac_state`` (``st_name`` in ``p_cont.m``,
#: ``p_exc.m``, ``p_pss.m``, ``p_dpw.m``, ``p_tg.m``), as names used in hinf_opt's state names
PST_STATE_KINDS: dict[int, str] = {
    1: "delta", 2: "omega", 3: "eqprime", 4: "psikd", 5: "edprime", 6: "psikq",
    7: "exc_V_TR", 8: "exc_V_As", 9: "exc_V_R", 10: "exc_Efd", 11: "exc_R_f",
    12: "pss1", 13: "pss2", 14: "pss3",
    15: "dpw1", 16: "dpw2", 17: "dpw3", 18: "dpw4", 19: "dpw5", 20: "dpw6",
    21: "tg1", 22: "tg2", 23: "tg3", 24: "tg4", 25: "tg5",
}
_EXCITER_CODES = range(7, 12)
_GOVERNOR_CODES = range(21, 26)

# input groups: b-matrix -> signal prefix and what its columns are
_PST_INPUTS = {"b_vr": ("vr", "exciter"), "b_pm": ("pm", "machine"), "b_pr": ("pr", "governor")}
# output groups: c-matrix -> signal prefix and what its rows are
_PST_OUTPUTS = {"c_spd": ("spd", "machine"), "c_p": ("p", "machine"), "c_v": ("v", "bus"),
                "c_ang": ("ang", "bus"), "c_t": ("t", "machine"), "c_pm": ("pmech", "machine"),
                "c_Efd": ("efd", "exciter")}
# feedthrough d-matrices written by p_file.m: name -> (output group, input group)
_PST_FEEDTHROUGH = {"d_pvr": ("c_p", "b_vr"), "d_vvr": ("c_v", "b_vr"),
                    "d_angvr": ("c_ang", "b_vr"), "d_ppr": ("c_p", "b_pr"),
                    "d_vpr": ("c_v", "b_pr"), "d_angpr": ("c_ang", "b_pr")}
_DEFAULT_INPUTS = ("b_vr", "b_pm")
_DEFAULT_OUTPUTS = ("c_spd", "c_p", "c_v")


@dataclass
class PSTModel:
    """A PST small-signal model: the plant and what PST's tables say about it.

    ``plant``: inputs ``vr<k>`` (exciter voltage references), ``pm<k>`` (mechanical powers),
    ``pr<k>`` (governor references) for machines k, then any other ``b_<x>`` present as
    ``<x><i>``; outputs ``spd<k>``, ``p<k>``, ``t<k>``, ``pmech<k>``, ``efd<k>`` for machines
    k, ``v<b>``, ``ang<b>`` for buses b (bus numbers from ``bus(:,1)`` if the file has ``bus``,
    else 1..nbus), then any other ``c_<x>``; states ``mac<k>.<kind>`` from ``mac_state`` (kinds
    in `PST_STATE_KINDS`) and ``x<i>`` for states past the machines' (motors, SVCs, HVDC, ...).
    Machine numbers k are PST's internal machine indices (rows of ``mac_con``, column 3 of
    ``mac_state``), 1-based.

    ``states``: one dict per ``mac_state`` row (``index`` 1-based, ``code``, ``kind``,
    ``machine``); ``machines`` / ``exciter_machines`` / ``governor_machines``: the machine
    indices the ``*_machine`` groups map to; ``buses``: the labels of bus rows;
    ``machine_numbers``: ``mac_con(:,1)`` (external numbers) if the file has ``mac_con``;
    ``inputs`` / ``outputs`` / ``feedthrough``: the variables used, in order; ``ignored``: the
    ``b_*``, ``c_*``, ``d_*`` variables present but not used, with the reason.
    """

    plant: Plant
    states: tuple[dict, ...]
    machines: tuple[int, ...]
    exciter_machines: tuple[int, ...]
    governor_machines: tuple[int, ...]
    buses: tuple[int, ...] | None
    machine_numbers: tuple[int, ...] | None
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    feedthrough: tuple[str, ...]
    ignored: dict[str, str] = field(default_factory=dict)
    source: str = ""


def _label(prefix: str, idx) -> str:
    return f"{prefix}_{idx}" if prefix[-1:].isdigit() else f"{prefix}{idx}"


def _pst_mac_state(data, src, n_states):
    ms = _matrix(data, "mac_state", src)
    if ms.shape[1] != 3:
        raise ModelError(f"has {ms.shape[1]} columns, expected 3 (state number, state type, "
                         "machine)", source=src, field="mac_state")
    if ms.shape[0] > n_states:
        raise ModelError(f"has {ms.shape[0]} rows but a_mat has only {n_states} states",
                         source=src, field="mac_state")
    if np.any(ms != np.round(ms)) or np.any(ms < 1):
        raise ModelError("entries must be positive integers", source=src, field="mac_state")
    ms = ms.astype(int)
    if not np.array_equal(ms[:, 0], np.arange(1, ms.shape[0] + 1)):
        raise ModelError("column 1 (state number) must count 1, 2, ... (svm_mgen numbers the "
                         "machine states first)", source=src, field="mac_state")
    if np.any(np.diff(ms[:, 2]) < 0):
        raise ModelError("column 3 (machine) must be non-decreasing (svm_mgen lists each "
                         "machine's states together)", source=src, field="mac_state")
    seen = set()
    for code, mach in ms[:, 1:]:
        if (code, mach) in seen:
            raise ModelError(f"machine {mach} has state type {code} twice", source=src,
                             field="mac_state")
        seen.add((code, mach))
    return ms


def _pst_group_machines(data, src, ms, key, size, kind) -> tuple[int, ...]:
    """Machine indices of the columns (b) / rows (c) of a per-machine/exciter/governor group."""
    with_states = tuple(int(k) for k in np.unique(ms[:, 2]))
    if kind == "machine":
        if size == len(with_states):
            return with_states
        # PSTess: one column per machine, infinite-bus machines (no states) included
        n_mac = _matrix(data, "mac_con", src).shape[0] if "mac_con" in data else max(with_states)
        if size == n_mac:
            return tuple(range(1, size + 1))
        raise ModelError(f"has {size} {'columns' if key.startswith('b_') else 'rows'}, "
                         f"expected one per machine ({len(with_states)} machines have states "
                         f"in mac_state, {n_mac} in {'mac_con' if 'mac_con' in data else 'all'})",
                         source=src, field=key)
    codes = _EXCITER_CODES if kind == "exciter" else _GOVERNOR_CODES
    con = "exc_con" if kind == "exciter" else "tg_con"
    if con in data and "mac_con" in data:  # columns follow the machine order (p_cont.m loop)
        mac_no = _matrix(data, "mac_con", src)[:, 0]
        ctl = _matrix(data, con, src)
        idx = []
        for num in ctl[:, 1]:
            hit = np.flatnonzero(mac_no == num)
            if hit.size != 1:
                raise ModelError(f"names machine {num:g}, which is not in mac_con(:,1)",
                                 source=src, field=con)
            idx.append(int(hit[0]) + 1)
        machs = tuple(sorted(idx))
    else:
        machs = tuple(int(k) for k in np.unique(ms[np.isin(ms[:, 1], codes), 2]))
        if len(machs) != size and size == len(with_states):
            machs = with_states
    if len(machs) != size:
        raise ModelError(f"has {size} {'columns' if key.startswith('b_') else 'rows'} but "
                         f"{len(machs)} machines have {kind}s ({list(machs)}); save {con} and "
                         "mac_con with the model so the columns can be matched to machines",
                         source=src, field=key)
    return machs


def load_pst(path, *, name: str | None = None, inputs: Sequence[str] | None = None,
             outputs: Sequence[str] | None = None, feedthrough: bool = True) -> PSTModel:
    """Load a linearised model saved from PST's ``svm_mgen`` (a ``.mat`` workspace).

    What the variables are (from PST's own code: ``svm_mgen.m``, ``p_cont.m``, ``p_file.m``,
    ``p_exc.m``, ``p_pss.m``, ``p_dpw.m``, ``p_tg.m`` of PST 3 and of Sandia's PSTess,
    github.com/sandialabs/snl-pstess, ``pstess/archive_pstV3p0/`` and ``pstess/``):

    - ``a_mat`` (NumStates x NumStates): the state matrix, by finite differences;
    - ``b_vr`` (NumStates x n_exc): exciter voltage references, one column per machine with an
      exciter, in machine order (``p_cont.m`` counts ``vr_input`` up over machines k = 1..n_mac);
      ``b_pm`` (NumStates x machines): mechanical torque, ``0.5/H`` on each speed state (PST 3:
      one column per machine that is not an infinite bus; PSTess: one per machine);
      ``b_pr`` (NumStates x n_tg): governor references; other ``b_<x>`` (SVC, TCSC, load
      modulation, ...) one column per device;
    - ``c_spd``, ``c_p``, ``c_t``, ``c_pm`` (machines x NumStates): speed, electrical power,
      electrical torque, mechanical power; ``c_v``, ``c_ang`` (buses x NumStates): bus voltage
      magnitudes and angles; ``c_Efd`` (n_exc x NumStates); line flows ``c_pf1`` ... (lines x
      NumStates);
    - ``d_pvr``, ``d_vvr``, ``d_angvr``, ``d_ppr``, ``d_vpr``, ``d_angpr``: feedthrough from
      ``vr``/``pr`` to ``p``/``v``/``ang`` (PST computes ``d_vvr`` as ``abs(v2 - v1)/pert``, the
      magnitude of the complex voltage change; it is zero for exciters with a lag);
    - ``mac_state`` (machine states x 3): column 1 the state number (1, 2, ...: machine states
      come first in the state vector), column 2 the state type (``st_name``:
      `PST_STATE_KINDS`, e.g. 1 rotor angle, 2 speed, 3 E'q, 10 Efd, 12-14 PSS, 21-25 turbine
      governor; note ``p_exc.m`` records a ``smppi`` exciter's Efd as 9), column 3 the machine.

    If ``svm_mgen`` was told to use machine 1 as the angle reference, the angle states are
    relative to machine 1 (``p_ang`` transform) and the zero eigenvalue is gone; otherwise the
    model has PST's reference-angle mode at 0.

    ``inputs`` / ``outputs``: the b-/c-variables to use, in order (e.g. ``["b_vr"]``,
    ``["c_spd"]``); default: ``b_vr``, ``b_pm`` and ``c_spd``, ``c_p``, ``c_v`` (required),
    then every other ``b_*`` / ``c_*`` whose shape fits (the rest are listed in
    ``PSTModel.ignored``). ``feedthrough``: fill D from the ``d_*`` variables whose groups are
    both used (a misfitting shape is an error; pass ``feedthrough=False`` to ignore them).
    """
    data, src = _read_mat(path)
    A = _matrix(data, "a_mat", src)
    if A.shape[0] != A.shape[1]:
        raise ModelError(f"must be square, got {A.shape[0]}x{A.shape[1]}", source=src,
                         field="a_mat")
    ns = A.shape[0]
    if ns == 0:
        raise ModelError("is empty", source=src, field="a_mat")
    ms = _pst_mac_state(data, src, ns)
    ignored: dict[str, str] = {}

    def choose(prefix, explicit, defaults, known):
        if explicit is not None:
            chosen = [str(k) for k in explicit]
            for k in chosen:
                if not k.startswith(prefix):
                    raise ModelError(f"'{k}' is not a {prefix}* variable", source=src,
                                     field="inputs" if prefix == "b_" else "outputs")
                _matrix(data, k, src)  # missing -> error naming it
            return chosen, set(chosen)
        for k in defaults:
            if k not in data:
                raise ModelError("variable missing from the file (svm_mgen writes it; b_vr only "
                                 "when the model has exciters); pass inputs=/outputs= to load "
                                 "without it", source=src, field=k)
        extra = [k for k in data if k.startswith(prefix) and k not in defaults]
        extra.sort(key=lambda k: (k not in known, list(known).index(k) if k in known else 0, k))
        return list(defaults) + extra, set(defaults)

    in_keys, in_required = choose("b_", inputs, _DEFAULT_INPUTS, _PST_INPUTS)
    out_keys, out_required = choose("c_", outputs, _DEFAULT_OUTPUTS, _PST_OUTPUTS)
    buses = None
    if "bus" in data:
        bus = _matrix(data, "bus", src)
        buses = tuple(int(b) for b in bus[:, 0]) if bus.size else None
    groups: dict[str, tuple] = {}  # key -> (matrix, labels)
    machine_sets: dict[str, tuple[int, ...]] = {}

    def take(key, is_input, required):
        try:
            M = _matrix(data, key, src)
            if is_input and M.shape[0] != ns:
                raise ModelError(f"has {M.shape[0]} rows, expected {ns} (one per state of "
                                 "a_mat)", source=src, field=key)
            if not is_input and M.shape[1] != ns:
                raise ModelError(f"has {M.shape[1]} columns, expected {ns} (one per state of "
                                 "a_mat)", source=src, field=key)
            size = M.shape[1] if is_input else M.shape[0]
            spec = (_PST_INPUTS if is_input else _PST_OUTPUTS).get(key)
            if spec is None:
                prefix = key[2:]
                if not re.fullmatch(r"[A-Za-z_]\w*", prefix):
                    raise ModelError("cannot name its signals", source=src, field=key)
                labels = [_label(prefix, i + 1) for i in range(size)]
            elif spec[1] == "bus":
                if buses is not None and len(buses) == size:
                    labels = [_label(spec[0], b) for b in buses]
                else:
                    labels = [_label(spec[0], i + 1) for i in range(size)]
            else:
                machs = _pst_group_machines(data, src, ms, key, size, spec[1])
                machine_sets[spec[1]] = machs
                labels = [_label(spec[0], k) for k in machs]
        except ModelError as exc:
            if required:
                raise
            ignored[key] = exc.problem
            return
        groups[key] = (M, labels)

    for k in in_keys:
        take(k, True, k in in_required)
    for k in out_keys:
        take(k, False, k in out_required)
    ins = [k for k in in_keys if k in groups]
    outs = [k for k in out_keys if k in groups]
    if not ins:
        raise ModelError("no input matrix (b_*) could be used", source=src, field="inputs")
    if not outs:
        raise ModelError("no output matrix (c_*) could be used", source=src, field="outputs")
    B = np.hstack([groups[k][0] for k in ins])
    C = np.vstack([groups[k][0] for k in outs])
    D = np.zeros((C.shape[0], B.shape[1]))
    col0 = dict(zip(ins, np.cumsum([0] + [groups[k][0].shape[1] for k in ins])))
    row0 = dict(zip(outs, np.cumsum([0] + [groups[k][0].shape[0] for k in outs])))
    used_d = []
    for key in sorted(k for k in data if k.startswith("d_")):
        if key not in _PST_FEEDTHROUGH:
            ignored[key] = "not a feedthrough matrix hinf_opt knows"
            continue
        out_g, in_g = _PST_FEEDTHROUGH[key]
        if not feedthrough or out_g not in groups or in_g not in groups:
            ignored[key] = ("feedthrough=False" if not feedthrough
                            else f"{out_g} or {in_g} not loaded")
            continue
        r, c = groups[out_g][0].shape[0], groups[in_g][0].shape[1]
        Dk = _matrix(data, key, src)
        if Dk.shape != (r, c):
            raise ModelError(f"has shape {Dk.shape[0]}x{Dk.shape[1]}, expected {r}x{c} "
                             f"({out_g} rows x {in_g} columns); pass feedthrough=False to "
                             "ignore the d_* matrices", source=src, field=key)
        D[row0[out_g]:row0[out_g] + r, col0[in_g]:col0[in_g] + c] = Dk
        used_d.append(key)
    for key in data:
        if key.startswith(("b_", "c_")) and key not in groups and key not in ignored:
            ignored[key] = "not requested"
    states_tab, names = [], []
    for (idx, code, mach) in ms:
        kind = PST_STATE_KINDS.get(int(code), f"s{int(code)}")
        states_tab.append({"index": int(idx), "code": int(code), "kind": kind,
                           "machine": int(mach)})
        names.append(f"mac{int(mach)}.{kind}")
    names += [f"x{i + 1}" for i in range(ms.shape[0], ns)]
    mac_numbers = None
    if "mac_con" in data:
        mc = _matrix(data, "mac_con", src)
        mac_numbers = tuple(int(v) for v in mc[:, 0]) if mc.size else None
    plant = Plant(A, B, C, D, state_names=names,
                  input_names=[s for k in ins for s in groups[k][1]],
                  output_names=[s for k in outs for s in groups[k][1]],
                  name=name if name is not None else os.path.splitext(os.path.basename(src))[0],
                  source=src)
    return PSTModel(
        plant=plant, states=tuple(states_tab),
        machines=tuple(int(k) for k in np.unique(ms[:, 2])),
        exciter_machines=machine_sets.get("exciter", ()),
        governor_machines=machine_sets.get("governor", ()),
        buses=buses, machine_numbers=mac_numbers, inputs=tuple(ins), outputs=tuple(outs),
        feedthrough=tuple(used_d), ignored=ignored, source=src)


# ---------------------------------------------------------------------------------------------
# COMPleib
# ---------------------------------------------------------------------------------------------


def load_compleib(path, *, name: str | None = None, data: bytes | None = None
                  ) -> GeneralizedPlant:
    """Load a COMPleib problem (Leibfritz, COMPleib: COnstrained Matrix-optimization Problem
    library) saved from MATLAB: ``[A,B1,B,C1,C,D11,D12,D21,nx,nw,nu,nz,ny] = COMPleib('AC1')``
    then ``save ac1.mat A B1 B C1 C D11 D12 D21`` (``nx``, ``nw``, ``nu``, ``nz``, ``ny`` may be
    saved too; they are checked).

    COMPleib's convention: ``x' = A x + B1 w + B u``, ``z = C1 x + D11 w + D12 u``,
    ``y = C x + D21 w``, closed by static output feedback ``u = K y``; minimise
    ``||T_zw||_inf``. That is hinf_opt's standard form (``u = K y``, positive), so the
    generalised plant takes the blocks as they are: B2 = B, C2 = C and D22 = the file's ``D22``
    if present, else zero. Signals: exogenous ``w1..``, controls ``u1..``, performance
    ``z1..``, measurements ``y1..``.  ``data``: the file's bytes when they were read already
    (``path`` then only names the source).

    The file must be a regular file of at most `MAX_MAT_BYTES` whose compressed variables
    expand to at most `MAX_MAT_EXPANDED` bytes (`ModelError` otherwise).
    """
    data, src = _read_mat(path, data)
    A = _matrix(data, "A", src)
    if A.shape[0] != A.shape[1]:
        raise ModelError(f"must be square, got {A.shape[0]}x{A.shape[1]}", source=src,
                         field="A")
    nx = A.shape[0]
    B1 = _matrix(data, "B1", src, shape=(nx, None))
    B = _matrix(data, "B", src, shape=(nx, None))
    C1 = _matrix(data, "C1", src, shape=(None, nx))
    C = _matrix(data, "C", src, shape=(None, nx))
    nw, nu, nz, ny = B1.shape[1], B.shape[1], C1.shape[0], C.shape[0]
    D11 = _matrix(data, "D11", src, shape=(nz, nw))
    D12 = _matrix(data, "D12", src, shape=(nz, nu))
    D21 = _matrix(data, "D21", src, shape=(ny, nw))
    D22 = _matrix(data, "D22", src, shape=(ny, nu), required=False)
    for key, value in (("nx", nx), ("nw", nw), ("nu", nu), ("nz", nz), ("ny", ny)):
        if key in data:
            got = _matrix(data, key, src)
            if got.size != 1 or got.item() != value:
                raise ModelError(f"is {got.ravel().tolist()} but the matrices give {value}",
                                 source=src, field=key)
    return GeneralizedPlant.from_blocks(
        A, B1, B, C1, C, D11, D12, D21, D22,
        exogenous=[f"w{i + 1}" for i in range(nw)], controls=[f"u{i + 1}" for i in range(nu)],
        performance=[f"z{i + 1}" for i in range(nz)],
        measurements=[f"y{i + 1}" for i in range(ny)],
        name=name if name is not None else os.path.splitext(os.path.basename(src))[0],
        source=src)

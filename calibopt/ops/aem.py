"""A CCSDS Attitude Ephemeris Message (ADM, CCSDS 504.0-B-1, KVN) of a planned maneuver.

Written here (about 60 lines of text formatting) rather than with a library: ``ccsds-ndm`` (Imre) is GPL-3, which
an MIT package cannot depend on, and ``ccsds-ndm-py`` is a 0.0.x native build that installs under the same import
name as the first. The tests read every message back with ``ccsds-ndm``, a reader calibopt did not write.

One segment per reference frame: the body (``SC_BODY_1``) with respect to ``RTN`` (the orbital frame; the paper's
X0 Y0 Z0 are T, R, -N) and, when the orbit's orientation is known, with respect to its inertial frame
(``EME2000`` for elements, ``TEME`` for SGP4, an OEM's ``REF_FRAME``). ``ATTITUDE_DIR = A2B`` and
``QUATERNION_TYPE = LAST``: each data line is ``epoch Q1 Q2 Q3 QC``, the passive quaternion that maps a vector's
components in the reference frame to the body frame (:mod:`calibopt.ops.attitude`).
"""

from __future__ import annotations

from datetime import datetime, timezone

import numpy as np

from calibopt._version import __version__
from calibopt.ops.attitude import body_quaternions
from calibopt.ops.commands import CommandPlan, Epoch, inertial_state, samples
from calibopt.timescales import utc_text


def aem_text(p: CommandPlan, epoch: Epoch, step_s: float, object_name: str, orbit=None,
             object_id: str = "UNKNOWN", comments: tuple[str, ...] = ()) -> str:
    """The AEM of the whole command table, sampled every ``step_s`` [s] (the table's last instant included)."""
    t, psi = samples(p, step_s)
    state = inertial_state(orbit, t)
    _, q_rtn, q_in = body_quaternions(psi, *(state or (None, None)))
    now = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")
    lines = ["CCSDS_AEM_VERS = 1.0"]
    lines += [f"COMMENT {c}" for c in comments]
    lines += [f"CREATION_DATE = {now}", f"ORIGINATOR = calibopt {__version__}", ""]
    stamps = [utc_text(epoch.at(x))[:-1] for x in t]  # KVN epochs carry no zone letter (TIME_SYSTEM says UTC)
    segments = [("RTN", q_rtn, "body w.r.t. the orbital frame RTN (paper X0 = T, Y0 = R, Z0 = -N)")]
    if q_in is not None:
        segments.append((orbit.inertial_frame, q_in, f"body w.r.t. {orbit.inertial_frame} ({orbit.source})"))
    for frame, q, note in segments:
        lines += ["META_START", f"COMMENT {note}", f"OBJECT_NAME = {object_name}", f"OBJECT_ID = {object_id}",
                  "CENTER_NAME = EARTH", f"REF_FRAME_A = {frame}", "REF_FRAME_B = SC_BODY_1", "ATTITUDE_DIR = A2B",
                  "TIME_SYSTEM = UTC", f"START_TIME = {stamps[0]}", f"USEABLE_START_TIME = {stamps[0]}",
                  f"USEABLE_STOP_TIME = {stamps[-1]}", f"STOP_TIME = {stamps[-1]}", "ATTITUDE_TYPE = QUATERNION",
                  "QUATERNION_TYPE = LAST", "INTERPOLATION_METHOD = LINEAR", "INTERPOLATION_DEGREE = 1",
                  "META_STOP", "", "DATA_START"]
        lines += [f"{s} {a:.12f} {b:.12f} {c:.12f} {d:.12f}" for s, (a, b, c, d) in zip(stamps, np.asarray(q))]
        lines += ["DATA_STOP", ""]
    return "\n".join(lines)

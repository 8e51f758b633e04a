"""Scripted acceptance tests: TOML scenarios of steps with expectations, run on any backend.

A scenario names its bench (an inline ``[bench]`` table with the keys of a bench file, or
``bench.file``) and a list of ``[[steps]]``. Each step has ``do`` (the action), an optional
``label`` (unique: a label names one step) and optional ``expect`` table checked over that
step's ticks. The whole file is validated before the bench starts: unknown keys, wrong types
and impossible steps (unreachable goals, joints outside limits, unknown faults, comparisons of
unknown labels) are refused with the file and the key (``steps[3].v_max``) named.

The package, by job: :mod:`~hil.scenario.schema` (reading and checking the file),
:mod:`~hil.scenario.runner` (running it on a bench), :mod:`~hil.scenario.expect` (the
expectations and results), :mod:`~hil.scenario.junit` (JUnit XML and the summary). A step is
an object of :mod:`hil.steps` — the same classes the demo, the pytest plugin and the tools run;
its class is its schema (:data:`ACTIONS`, by ``do``).

Actions (``do``) and their keys:

============ ===================================================================================
enable       —
disable      —
home         ``profile``, ``speed_scale``
move_joint   ``to_deg`` or ``by_deg`` (6 joint angles), ``profile``, ``speed_scale``, shaper keys
move_linear  ``to_xyz_m`` or ``by_xyz_m``, ``rpy_deg`` (tool orientation; default: unchanged),
             ``profile`` ("T"/"S"), ``v_max``, ``a_max``, ``j_max`` and shaper keys
             (``shaper`` "ZV"/"ZVD"/"ZVDD"/"EI", ``shaper_hz``, ``shaper_zeta``)
jog          ``axis`` (x y z rx ry rz), ``speed`` (m/s or rad/s), ``seconds``, ``frame``
wait         ``seconds``
stop         ``settle_s``
mark         — (an event named by the step's ``label`` in the recording)
inject       ``fault`` (see :mod:`hil.faults`), ``params`` (table)
reset_fault  —
set_param    ``name`` (see :mod:`hil.params`), ``value``: applied at the next tick, an event there
compare      ``metric``, ``baseline`` and ``candidate`` (labels of earlier moves),
             ``min_reduction_pct``
capture      ``name``, ``pre_s``, ``post_s``, ``signals``, ``decimation``: a capture triggered
             where the step runs
stream       ``space`` ("joint"/"cartesian"), ``targets`` (tables ``at_s`` + ``to_deg``, or
             ``to_xyz_m`` [+ ``rpy_deg``], or ``stop = true``: a quick stop), ``speed_scale``,
             ``hold_s``, ``settle_s``: online (Ruckig) motion, its target changed while it moves
             (:mod:`hil.stream_step`)
excite       ``joint``, ``signal``, ``amplitude_deg``, ``f0_hz``, ``f1_hz``, ``duration_s``, ...
             (:mod:`hil.excite_step`): a signal on one joint's setpoint, the others holding
============ ===================================================================================

Motion steps (home, move_joint, move_linear) take ``settle_s`` (time recorded after the motion
ends, part of the step) and ``timeout_s`` (default 60 s). Times count time (slots): a ``wait``,
``settle_s``, a jog's ``seconds`` and the timeouts include the slots a real-time loop skipped.
A key a step does not name (``speed_scale``, ``v_max``/``a_max``/``j_max``, ``shaper_hz``/
``shaper_zeta`` with a ``shaper``, a jog's ``speed``) takes the bench's default, a tunable
parameter (``motion.*``, ``shaper.*``, ``jog.*`` in :mod:`hil.params`; ``set_param`` changes it
for the moves after); an ``inject`` without a fault parameter takes ``fault.NAME.KEY``.

Expectations (``expect`` keys):

* ``tracking_error_max_rad`` — max over the step of ``|q_set − q|`` (any joint);
* ``final_position_tol_m`` / ``final_rotation_tol_rad`` — the measured pose at the end of the
  step against the step's goal;
* ``vibration`` — table ``{METRIC_max = bound}`` for any Table 2 metric or ``band_10_30_max``
  over the step (same signal definition as the demo);
* ``fault_within_ticks`` (+ ``fault_contains``) — a fault must be raised within that many ticks
  of the step's start; ``no_fault`` (default true unless a fault is expected);
* ``drive_states`` — ``"enabled"``, ``"disabled"`` or ``"fault"`` at the end of the step;
* ``signal_max_abs`` — table ``{"signal name or glob" = bound}``: max ``|value|`` over the step
  of every recorded signal the name/glob selects (``robot-hil signals`` lists the names), e.g.
  ``{ "joint*.follow_err_rad" = 1e-3 }``;
* scenario-wide ``[expect]``: ``max_overruns``, ``max_skipped`` (loop health),
  ``allow_data_loss`` (default false: recording rows lost to a full ring fail the run).

Recording: the run is streamed to ``<out>/recording.mf4`` (signal names of ``robot-hil
signals``). Triggered captures, each its own MF4 beside it (``recording.<name>.<k>.mf4``):
``[[capture]]`` tables with ``name``, ``start`` (trigger table: ``kind`` = ``above``/``below``/
``rising``/``falling`` with ``signal`` and ``level``, or ``event`` with an ``event`` label glob,
e.g. ``"FAULT: following error*"``; the bench marks ``"done: <step label>"`` at each step's
end), optional ``stop`` (a trigger), ``pre_s``, ``post_s``, ``signals`` (names/globs),
``decimation``, ``max_count``; and the step ``do = "capture"``.
"""

from hil.scenario.expect import Check, ScenarioResult, StepResult
from hil.scenario.junit import write_junit, write_summary
from hil.scenario.runner import ScenarioRunner, run_file
from hil.scenario.schema import (METRICS, Scenario, ScenarioError, capture_spec, load_scenario, safe_name,
                                 scenario_from_dict, validate_step)
from hil.steps import ACTIONS

__all__ = ["ACTIONS", "METRICS", "Check", "Scenario", "ScenarioError", "ScenarioResult", "ScenarioRunner",
           "StepResult", "capture_spec", "load_scenario", "run_file", "safe_name", "scenario_from_dict",
           "validate_step", "write_junit", "write_summary"]

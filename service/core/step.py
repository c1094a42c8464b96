"""One control step of one house: the decision of a slot, as one pure function.

For slot k, from what the house carries between steps (:class:`HouseState`)::

    x[k|k−1] → verdict on y[k] → x[k|k] (Kalman) → ErrorS → plan (MPC)
             → command and its fallbacks → re-identification due?

:func:`control_step` ``(state, reading, inputs, version, rules) → (state, decision)``
is the only place where a slot is decided. It is called by the house's
controller (:mod:`service.core.controller`, which assembles its inputs),
whose two adapters add no rule: the in-process closed loop
(:mod:`service.core.closed_loop`) keeps the state in memory; the service
(:mod:`service.control.steps`) keeps it resident, rebuilds it from the stored
steps and samples where it must, persists the decision, then publishes its
command.

The state returned assumes the command is applied as planned over slot k,
with the horizon's first-slot disturbances; :func:`applied` replaces that
assumption by what was applied once it is known (the gateway's report, the
plant's).

The verdict (:mod:`service.core.readings`): only a believed reading corrects
the predictor; after ``silent_limit_slots`` steps without one, the command
is the model's steady-state power (:func:`~service.core.mpc.fallback_power_w`)
instead of the plan's.

ErrorS (:mod:`service.core.adaptation`) is computed over the ``window``
steps before k and k itself, when they are consecutive steps and all lie
after ``window_start_s``. A re-identification that ends, accepted or not,
restarts the window (:func:`restart_window`, the one place that rule lives):
its errors were made by a model no longer in force, or they are the data
that just failed to give a better one.

Devices that take setpoints (``command = "setpoint"``): in ``mpc`` mode the
decision carries the slot's setpoint, ``setpoint_c``, and no power; the
device's own thermostat (the gateway's, for an emulated one) heats to it.
The setpoint is the one whose power, on the house's learned device response
(:mod:`service.core.device_response`), is the plan's first slot
(:func:`device_setpoint`); the step learns that response from the slot
before (the setpoint sent, the reading, the power the device then drew) and
carries it in :attr:`HouseState.device`. The state assumes the power the
response expects (:attr:`Decision.expected_w`) until the power applied is
known (:func:`applied`). Without a plan to follow (one that failed, or a
power that is not finite) and silent too long, it is :func:`safe_setpoint_c`,
flagged :data:`~service.core.mpc.SAFE_COMMAND` as the power path's fallback is.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Final, Literal

import numpy as np
from numpy.typing import NDArray

from service.core.adaptation import AdaptationSettings, Monitor, StepRecord, wants_update
from service.core.device_response import DeviceResponse, DeviceTrack, broken, fitted, observe
from service.core.horizon import HorizonInputs
from service.core.identify import IdentificationError, estimate_te0
from service.core.kalman import SeriesFilter, correct, predict
from service.core.model import DiscreteModel, Params3R2C
from service.core.mpc import INACCURATE, MPC, OPTIMAL, SAFE_COMMAND, Plan, fallback_power_w
from service.core.readings import (
    MISSING,
    OK,
    SENSOR_LIMIT,
    Recent,
    SensorRules,
    judge_reading,
    silent_slots,
)
from service.core.series import SLOT_S, Series

FloatArray = NDArray[np.float64]
Mode = Literal["mpc", "shadow", "manual"]
MODES: Final = ("mpc", "shadow", "manual")
COMMANDS: Final = ("power", "setpoint")
"""What a house's device takes: a power (W) or an indoor setpoint (°C) for the slot."""
NO_MEASUREMENT = "no_measurement"
"""Plan flag: the slot had no indoor reading; the plan starts from the open-loop state."""
MANUAL = "manual"
"""The status of a step that does not plan: the local thermostat heats."""
DEFAULT_TI_C: Final = 20.0
"""The indoor temperature assumed for a house that has never sent a reading."""


@dataclass(frozen=True, slots=True)
class StepRules:
    """What a house's settings make of a step.

    ``mpc`` plans and commands; ``shadow`` plans and learns but commands
    nothing; ``manual`` does not plan (a local thermostat heats).
    """

    mode: Mode = "mpc"
    q_max_w: float = 3220.0
    adaptation: AdaptationSettings = field(default_factory=AdaptationSettings)
    sensor: SensorRules = field(default_factory=SensorRules)
    command: str = "power"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode: expected one of {MODES}, got {self.mode!r}")
        if self.command not in COMMANDS:
            raise ValueError(f"command: expected one of {COMMANDS}, got {self.command!r}")

    @property
    def memory_slots(self) -> int:
        """How many slots before k a step looks at (the ErrorS window, the verdict's)."""
        return max(self.adaptation.window, self.sensor.memory_slots)


@dataclass(frozen=True, slots=True)
class SlotRecord:
    """One slot before k: the reading as received, the inputs applied, its step if one ran.

    ``y`` is NaN where no indoor reading came; ``u`` is ``[Ta, Qh kW, Qint kW,
    Isol]``; ``verdict`` and ``x_filt`` (``x[j|j]``) are ``None`` where no
    step ran for the slot. ``setpoint_c`` is the setpoint a device followed over
    the slot, ``u``'s power measured (None: none, not followed, or its power not
    reported): what the device's response learns from.
    """

    slot_s: int
    y: float
    u: tuple[float, float, float, float]
    verdict: str | None = None
    x_filt: tuple[float, float] | None = None
    setpoint_c: float | None = None

    @property
    def believed(self) -> float:
        """The reading if its step believed it, else NaN."""
        return self.y if self.verdict == OK else float("nan")


@dataclass(frozen=True, slots=True)
class HouseState:
    """What a house's control carries from one step to the next.

    ``x_pred`` is ``x[k|k−1]`` for the slot to be stepped, ``None`` for a
    house with no estimate yet (the step starts from its reading). ``recent``
    holds the consecutive slots just before k, oldest first. ``history_slots``
    counts the slots of operation before k; ``job_open`` says a
    re-identification is queued or running. ``device`` is what the house has
    learned of its setpoint device (:mod:`service.core.device_response`; empty:
    the prior).
    """

    x_pred: tuple[float, float] | None = None
    recent: tuple[SlotRecord, ...] = ()
    window_start_s: int = 0
    history_slots: int = 0
    job_open: bool = False
    device: DeviceTrack = field(default_factory=DeviceTrack)


@dataclass(frozen=True, slots=True)
class ModelVersion:
    """A parameter-set version as the step uses it: its model and its MPC, built once.

    ``fitted`` is the record it was fitted to, ``(start_s, end_s, Te0)`` (the
    envelope's temperature at the start, as the fit found it), for a version
    fitted to the house's own record; None for a default or an upload.
    """

    version: int
    params: Params3R2C
    model: DiscreteModel
    mpc: MPC
    fitted: tuple[int, int, float] | None = None

    @classmethod
    def of(
        cls,
        version: int,
        params: Params3R2C,
        mpc: MPC,
        fitted: tuple[int, int, float] | None = None,
    ) -> ModelVersion:
        return cls(version, params, params.discretise(), mpc, fitted)


@dataclass(frozen=True, slots=True)
class Decision:
    """Everything a step decided for slot ``slot_s``.

    ``reading_c`` is the believed reading (NaN if none); ``command_w`` the
    power for the radiators (``None`` in ``shadow`` and ``manual``); ``status``
    the plan's status or ``manual``; ``flags`` the plan's fallbacks and the
    verdict's; ``reidentify`` whether the adaptation rule asks for a re-fit.
    ``setpoint_c`` is the setpoint of a device that takes setpoints (°C;
    ``None`` unless ``command`` is ``setpoint`` in ``mpc`` mode, where
    ``command_w`` is then ``None``); ``device_w`` the power the device's response
    expects from it (W) and ``device`` that response.
    """

    slot_s: int
    version: int
    verdict: str
    reading_c: float
    x_pred: tuple[float, float]
    x_filt: tuple[float, float]
    innovation_c: float
    error_s: float | None
    plan: Plan | None
    command_w: float | None
    status: str
    flags: tuple[str, ...]
    reidentify: bool
    setpoint_c: float | None = None
    device_w: float | None = None
    device: DeviceResponse | None = None
    cop: float | None = None
    """The heat source's COP over the slot (a heat pump's); None for resistance (1)."""

    @property
    def expected_elec_w(self) -> float | None:
        """The electric power :attr:`expected_w` draws (W): the heat over the slot's COP."""
        heat_w = self.expected_w
        return None if heat_w is None else heat_w / (self.cop or 1.0)

    @property
    def expected_w(self) -> float | None:
        """The power the step expects its command to draw over the slot (W): the power
        commanded, or for a setpoint what the device's response expects of it (until the
        power applied is known, :func:`applied`); None when it commands nothing."""
        if self.setpoint_c is not None:
            return self.device_w
        return self.command_w


def device_setpoint(
    plan: Plan, t_in_c: float, response: DeviceResponse, track: DeviceTrack
) -> tuple[float, float] | None:
    """``(setpoint °C, the power it is expected to draw W)`` for a device that takes setpoints:
    the setpoint whose power on ``response`` (its integral's share ``track.offset_w``, the
    reading ``t_in_c`` it acts on) is the plan's first slot
    (:meth:`~service.core.device_response.DeviceResponse.setpoint_c`). ``None`` when there
    is no plan to follow: its status is neither optimal nor inaccurate, or its power or the
    reading is not finite (the caller sends :func:`safe_setpoint_c`).
    """
    q_w = float(plan.q_heat_w[0])
    if plan.status not in (OPTIMAL, INACCURATE) or not np.isfinite(q_w + t_in_c):
        return None
    offset_w = track.offset_w(response)
    setpoint = response.setpoint_c(q_w, t_in_c, offset_w, SLOT_S / 3600)
    return setpoint, response.power_w(setpoint, t_in_c, offset_w, SLOT_S / 3600)


def safe_setpoint_c(inputs: HorizonInputs) -> float:
    """The setpoint without a plan to follow: the first slot's lower limit + 0.5 K, at most
    its upper limit (the setpoint's counterpart of :func:`~service.core.mpc.fallback_power_w`,
    which heats to the same)."""
    return min(float(inputs.t_low_c[0]) + 0.5, float(inputs.t_up_c[0]))


def control_step(
    state: HouseState,
    reading_c: float,
    inputs: HorizonInputs,
    version: ModelVersion,
    rules: StepRules,
) -> tuple[HouseState, Decision]:
    """Decide slot ``inputs.start_s`` from ``state`` and the indoor reading of that slot."""
    slot_s = inputs.start_s
    model = version.model
    recent = _consecutive_before(state.recent, slot_s)
    # A house that never sent a reading plans from DEFAULT_TI_C but makes no estimate of it.
    guessed = state.x_pred is None and not np.isfinite(reading_c) and not _readings(recent)
    if state.x_pred is None:
        t_in = reading_c if np.isfinite(reading_c) else _last_reading(recent)
        x_pred = at_rest(version.params, t_in, float(inputs.t_out_c[0]))
    else:
        x_pred = np.array(state.x_pred, dtype=float)

    verdict = judge_reading(
        reading_c, x_pred, _for_verdict(recent, reading_c, rules), model, rules.sensor
    )
    y = reading_c if verdict == OK else float("nan")
    x_filt, innovation = correct(x_pred, y, model)
    error_s = _error_s(recent, state.window_start_s, slot_s, y, x_filt, model, rules.adaptation)

    plan: Plan | None = None
    command_w: float | None = None
    setpoint_c: float | None = None
    device_w: float | None = None
    response: DeviceResponse | None = None
    track = state.device
    status = MANUAL
    flags: tuple[str, ...] = ()
    if rules.mode == "mpc" and rules.command == "setpoint":
        track = _device_learned(track, recent, slot_s, rules.q_max_w)
        response = fitted(track, rules.q_max_w, SLOT_S / 3600)
    if rules.mode != "manual":
        plan = version.mpc.solve(x_filt, inputs)
        fallbacks = list(plan.fallbacks)
        if verdict != OK:
            fallbacks.append(NO_MEASUREMENT if verdict == MISSING else f"reading_{verdict}")
        silent = silent_slots(verdict, [r.verdict for r in recent[-rules.sensor.memory_slots :]])
        q_heat_w = plan.q_heat_w
        too_long_silent = silent > rules.sensor.silent_limit_slots
        if too_long_silent:
            # Open loop for too long to plan on: the model's steady-state power instead.
            q_heat_w = plan.q_heat_w.copy()
            limit_w = rules.q_max_w
            if inputs.q_heat_max_w is not None:  # a heat pump's, at the slot's outdoor Ta
                limit_w = min(limit_w, float(inputs.q_heat_max_w[0]))
            q_heat_w[0] = fallback_power_w(version.params, float("nan"), inputs, limit_w)
            fallbacks += [SENSOR_LIMIT, SAFE_COMMAND]
        if response is not None:
            # Its thermostat heats; silent too long or without a plan to follow, it holds
            # the lower limit + 0.5 K. It acts on its own reading (else the estimate).
            t_in_c = reading_c if np.isfinite(reading_c) else float(x_filt[0])
            chosen = None if too_long_silent else device_setpoint(plan, t_in_c, response, track)
            if chosen is None:
                setpoint_c = safe_setpoint_c(inputs)
                offset_w = track.offset_w(response)
                device_w = response.power_w(setpoint_c, t_in_c, offset_w, SLOT_S / 3600)
                fallbacks.append(SAFE_COMMAND)
            else:
                setpoint_c, device_w = chosen
        flags = tuple(dict.fromkeys(fallbacks))
        plan = replace(plan, q_heat_w=q_heat_w, fallbacks=flags)
        status = plan.status
        if rules.mode == "mpc" and rules.command == "power":
            command_w = plan.command_w

    history_slots = state.history_slots + 1
    reidentify = wants_update(rules.adaptation, error_s, history_slots, state.job_open)
    decision = Decision(
        slot_s=slot_s,
        version=version.version,
        verdict=verdict,
        reading_c=y,
        x_pred=_pair(x_pred),
        x_filt=_pair(x_filt),
        innovation_c=innovation,
        error_s=error_s,
        plan=plan,
        command_w=command_w,
        status=status,
        flags=flags,
        reidentify=reidentify,
        setpoint_c=setpoint_c,
        device_w=device_w,
        device=response,
        cop=None if inputs.cop is None else float(inputs.cop[0]),
    )
    d = inputs.disturbances()[0]
    assumed = (float(d[0]), (decision.expected_w or 0.0) / 1000.0, float(d[1]), float(d[2]))
    record = SlotRecord(slot_s, float(reading_c), assumed, verdict, _pair(x_filt), setpoint_c)
    after = HouseState(
        x_pred=None if guessed else _pair(predict(x_filt, np.array(assumed), model)),
        recent=(*recent, record)[-rules.memory_slots :],
        window_start_s=state.window_start_s,
        history_slots=history_slots,
        job_open=state.job_open or reidentify,
        device=track,
    )
    return after, decision


def applied(
    state: HouseState, u: FloatArray, model: DiscreteModel, *, followed: bool = True
) -> HouseState:
    """The state after the last step with ``u`` (``[Ta, Qh kW, Qint kW, Isol]``) as applied;
    ``followed`` False: the device did not follow the step's setpoint (another heated)."""
    last = state.recent[-1]
    assert last.x_filt is not None, "applied() follows a control step"
    u4 = (float(u[0]), float(u[1]), float(u[2]), float(u[3]))
    x_pred = predict(np.array(last.x_filt), np.asarray(u, dtype=float), model)
    setpoint_c = last.setpoint_c if followed else None
    return replace(
        state,
        x_pred=None if state.x_pred is None else _pair(x_pred),
        recent=(*state.recent[:-1], replace(last, u=u4, setpoint_c=setpoint_c)),
    )


def _device_learned(
    track: DeviceTrack, recent: tuple[SlotRecord, ...], slot_s: int, q_max_w: float
) -> DeviceTrack:
    """``track`` with slot k−1 taken in: the setpoint the device followed, the reading it
    acted on, the power measured; a slot it did not follow (or none) ends the run."""
    last = recent[-1] if recent and recent[-1].slot_s == slot_s - SLOT_S else None
    if last is None or last.setpoint_c is None:
        return broken(track)
    return observe(track, last.setpoint_c, last.y, last.u[1] * 1000.0, q_max_w, SLOT_S / 3600)


def restart_window(state: HouseState, after_s: int) -> HouseState:
    """A re-identification ended: ErrorS counts steps after slot ``after_s`` only."""
    return replace(state, window_start_s=after_s, job_open=False)


def carried(
    x_filt: FloatArray, record: Series, model: DiscreteModel, *, take_first: bool
) -> FloatArray:
    """``x[k|k−1]`` from the last step's ``x[j|j]``, through ``record`` (slots j … k−1).

    The first row is the step's own slot: its reading is taken in only if
    ``take_first`` (it arrived after the step ran open loop). Readings of the
    slots after it correct the state as they go; NaN runs open loop.
    """
    x = np.array(x_filt, dtype=float)
    if take_first and np.isfinite(record.y[0]):
        x, _ = correct(x, float(record.y[0]), model)
    u = record.u
    x = predict(x, u[0], model)
    for k in range(1, len(record)):
        x, _ = correct(x, float(record.y[k]), model)
        x = predict(x, u[k], model)
    return x


def initial_state(
    params: Params3R2C, record: Series, te0_c: float | None = None
) -> FloatArray | None:
    """``x[k|k−1]`` for a version taking over at the end of ``record`` (k: the slot after it).

    The version's predictor is run over the record from ``[y0, Te0]``, with
    ``Te0`` estimated from the record unless given (a fit's own). With less
    than two days of readings, the last reading at rest; with none, ``None``.
    """
    measured = np.flatnonzero(np.isfinite(record.y))
    if measured.size < 2 * 96:
        if not measured.size:
            return None
        return at_rest(params, float(record.y[measured[-1]]), float(record.t_out_c[-1]))
    y0 = float(record.y[measured[0]])
    if te0_c is None:
        try:
            te0_c = estimate_te0(params, record)
        except IdentificationError:
            te0_c = y0
    result = SeriesFilter(record.y, record.u).run(params.discretise(), np.array([y0, te0_c]))
    return np.asarray(result.x_pred[-1])


def at_rest(params: Params3R2C, t_in_c: float, t_out_c: float) -> FloatArray:
    """``[Ti, Te]`` with the envelope at its steady state between indoors and outdoors."""
    p = params
    te = (p.UAie * t_in_c + p.UAea * t_out_c) / (p.UAie + p.UAea)
    return np.array([t_in_c, te])


def _consecutive_before(recent: tuple[SlotRecord, ...], slot_s: int) -> tuple[SlotRecord, ...]:
    """The records that end at slot k−1 without a gap (a gap breaks every window)."""
    expected = slot_s - SLOT_S
    kept = 0
    for record in reversed(recent):
        if record.slot_s != expected:
            break
        kept += 1
        expected -= SLOT_S
    return recent[len(recent) - kept :]


def _readings(recent: tuple[SlotRecord, ...]) -> list[float]:
    return [r.y for r in recent if np.isfinite(r.y)]


def _last_reading(recent: tuple[SlotRecord, ...]) -> float:
    readings = _readings(recent)
    return readings[-1] if readings else DEFAULT_TI_C


def _for_verdict(recent: tuple[SlotRecord, ...], y: float, rules: StepRules) -> Recent:
    """What :func:`judge_reading` looks at of the slots before k."""
    memory = recent[-rules.sensor.memory_slots :]
    window = rules.sensor.stuck_slots - 1
    origin = memory[-window] if len(memory) >= window else None
    frozen = origin is not None and all(r.y == y for r in memory[-window:])
    return Recent(
        raw=[r.y for r in memory],
        verdicts=[r.verdict for r in memory],
        u=np.array([r.u for r in memory[-window:]]) if frozen else None,
        x_start=origin.x_filt if frozen and origin is not None else None,
    )


def _error_s(
    recent: tuple[SlotRecord, ...],
    window_start_s: int,
    slot_s: int,
    y: float,
    x_filt: FloatArray,
    model: DiscreteModel,
    adaptation: AdaptationSettings,
) -> float | None:
    """ErrorS at slot k; ``None`` unless the ``window`` steps before k ran after the start."""
    window = adaptation.window
    steps = recent[-window:]
    if (
        len(steps) < window
        or steps[0].slot_s != slot_s - window * SLOT_S
        or steps[0].slot_s <= window_start_s
        or any(r.x_filt is None for r in steps)
    ):
        return None
    monitor = Monitor(
        records=tuple(StepRecord(r.believed, r.x_filt, r.u) for r in steps if r.x_filt)
    )
    monitor = monitor.push(StepRecord(y, _pair(x_filt), (0.0, 0.0, 0.0, 0.0)), window)
    return monitor.error_s(model, adaptation.error_mode, window)


def _pair(x: FloatArray) -> tuple[float, float]:
    return (float(x[0]), float(x[1]))

"""The reference radiator gateway: commands from Zenoh to a radiator driver, fail-safe.

It subscribes to ``{prefix}/{house}/command`` and to the house's
measurements (for its local thermostat), applies the commanded power to a
:class:`RadiatorDriver`, and publishes a heartbeat on ``{prefix}/{house}/gateway``.

Fail-safe. A command whose slot is over (older than the newest slot the
gateway has seen) is never applied. When a slot's command has not come
within ``wait_s`` of its measurement, the gateway holds the last valid
power for that one slot; after two slots without a valid command it falls
back to a local on-off thermostat at the comfort band's lower limit (+1 K),
says so in its heartbeat and log, and resumes as soon as commands return.

Setpoints. A house whose device takes setpoints (its ``command`` setting)
gets ``mpc`` commands with a ``setpoint_c`` and no power: the gateway's
local thermostat follows it, a PI on the slot's reading
(:func:`service.core.local_control.setpoint_follower`, the closed loop's too), and
applies its power with the source ``setpoint``. A manual setpoint goes to the
on-off thermostat, as before.

Refusals. The gateway is the last line before the radiators: it applies
only commands signed with its house's key (:mod:`service.bus.signing`), of
its own house, with a finite power within 0…``q_max_w`` (its own maximum)
or a setpoint (manual or the MPC's) within 5–28 °C. Anything else is refused, never
clamped: it is counted by reason, logged once per reason, reported on the
heartbeat, and the slot goes as one without a command (hold, then the
local thermostat).

A driver is anything with ``apply(slot_s, q_heat_w, source)``. The one here
publishes the power on ``{prefix}/{house}/actuator``, where the simulated
house takes it; a real driver would set the radiators' part-load ratio
(relay, Modbus, a smart plug's API) in the same call and return.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
import zenoh

from service.bus.commands import (
    FailSafe,
    RefusedCommandError,
    check_command,
    is_mpc_setpoint,
    load_key,
)
from service.core.comfort import ComfortSchedule
from service.core.local_control import OnOffThermostat, PIController, setpoint_follower
from service.core.series import SLOT_S
from service.schemas.bus import CommandMessage, MeasurementMessage
from service.schemas.common import from_s, to_s

log = logging.getLogger(__name__)


class RadiatorDriver(Protocol):
    def apply(self, slot_s: int, q_heat_w: float, source: str) -> None: ...


class ZenohActuator:
    """The emulated radiators: the power goes to the simulated house over Zenoh."""

    def __init__(self, session: zenoh.Session, key: str):
        self.publisher = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK
        )

    def apply(self, slot_s: int, q_heat_w: float, source: str) -> None:
        payload = {"slot": from_s(slot_s).isoformat(), "q_heat_w": q_heat_w, "source": source}
        self.publisher.put(json.dumps(payload))


@dataclass
class GatewayState:
    last_valid_w: float = 0.0
    slots: FailSafe = field(default_factory=FailSafe)
    heating: bool = False
    applied: int = 0
    fallback_slots: int = 0
    integral_kh: float = 0.0
    """The setpoint PI's integral (K·h), while it follows the MPC's setpoints."""
    refused: Counter[str] = field(default_factory=Counter)
    last_refusal: str | None = None


class Gateway:
    def __init__(
        self,
        session: zenoh.Session,
        house: str,
        driver: RadiatorDriver,
        *,
        key: bytes,
        prefix: str = "heatmpc",
        q_max_w: float = 3220.0,
        wait_s: float = 5.0,
        time_zone: str = "Europe/Oslo",
        follower: PIController | None = None,
    ):
        self.session = session
        self.house = house
        self.driver = driver
        self.key = key
        self.prefix = prefix
        self.q_max_w = q_max_w
        self.wait_s = wait_s
        self.time_zone = time_zone
        self.schedule = ComfortSchedule()
        self.thermostat = OnOffThermostat()
        # The device's own thermostat, when its setpoints come from the plan.
        self.follower = follower or setpoint_follower(q_max_w)
        self.state = GatewayState()
        self._refusals = threading.Lock()  # counted on Zenoh's threads, read on the gateway's
        self.commands: queue.Queue[CommandMessage] = queue.Queue()
        self.slots: queue.Queue[tuple[int, float | None]] = queue.Queue()
        self._early: dict[int, CommandMessage] = {}
        self._last_served: int | None = None
        self._last_t_in_c = 20.0
        base = f"{prefix}/{house}"
        self._subscribers = [
            session.declare_subscriber(f"{base}/command", self._on_command),
            session.declare_subscriber(f"{base}/measurements", self._on_measurement),
        ]
        self.heartbeat = session.declare_publisher(f"{base}/gateway")

    # Zenoh threads: check and hand on.
    def _on_command(self, sample: zenoh.Sample) -> None:
        try:
            command = check_command(sample.payload.to_bytes(), self.house, self.key, self.q_max_w)
        except RefusedCommandError as refused:
            self._refuse(refused)
            return
        self.commands.put(command)

    def _refuse(self, refused: RefusedCommandError) -> None:
        with self._refusals:
            self.state.refused[refused.reason] += 1
            self.state.last_refusal = str(refused)
            first = self.state.refused[refused.reason] == 1
        if first:
            log.warning("refused a command (%s); counted from now on", refused)

    def _on_measurement(self, sample: zenoh.Sample) -> None:
        try:
            message = MeasurementMessage.model_validate_json(sample.payload.to_bytes())
        except ValueError:
            return
        newest = max(message.samples, key=lambda s: s.time)
        self.slots.put((to_s(newest.time), newest.t_in_c))

    def run(self, stop_after_idle_s: float | None = None, watchdog_s: float = 1800.0) -> None:
        """Serve slots as the house reports them, until idle for ``stop_after_idle_s``.

        With no reading at all for ``watchdog_s`` of wall time (the sensors or
        the house's link are down), the local thermostat takes over on the
        last reading, every ``watchdog_s``, until readings come back.
        """
        quiet_since = time.monotonic()
        while True:
            waited = time.monotonic() - quiet_since
            timeout = watchdog_s
            if stop_after_idle_s is not None:
                timeout = min(timeout, stop_after_idle_s - waited)
            try:
                slot_s, t_in_c = self.slots.get(timeout=max(timeout, 0.01))
            except queue.Empty:
                if (
                    stop_after_idle_s is not None
                    and time.monotonic() - quiet_since >= stop_after_idle_s
                ):
                    return
                self.watchdog()
                continue
            quiet_since = time.monotonic()
            while not self.slots.empty():  # a backlog: serve the newest slot only
                slot_s, t_in_c = self.slots.get_nowait()
            self.serve_slot(slot_s, t_in_c)

    def watchdog(self) -> None:
        """No readings: the local thermostat on the last one, at the band of the wall clock."""
        now_s = int(time.time()) // 900 * 900
        low = float(self.schedule.band(np.array([now_s]), self.time_zone)[0][0])
        state = self.state
        if not state.slots.failed_safe:
            log.warning("no reading from the house: local thermostat on the last reading")
        state.slots.missed = max(state.slots.missed, state.slots.hold_slots + 1)
        state.heating = self.thermostat.step(state.heating, self._last_t_in_c, low)
        power = self.q_max_w if state.heating else 0.0
        state.fallback_slots += 1
        self.driver.apply(now_s, power, "fallback")

    def serve_slot(self, slot_s: int, t_in_c: float | None) -> None:
        """Apply the power of ``slot_s`` (a slot already served, or older, is ignored).

        A slot without an indoor reading is served all the same; the local
        thermostat then goes by the last reading.
        """
        if self._last_served is not None and slot_s <= self._last_served:
            return
        self._last_served = slot_s
        if t_in_c is None:
            t_in_c = self._last_t_in_c
        self._last_t_in_c = t_in_c
        command = self._command_for(slot_s)
        state = self.state
        failed_safe = state.slots.failed_safe
        served = state.slots.served(command is not None)
        if command is not None:
            if failed_safe:
                log.info("commands are back at %s: MPC control resumes", from_s(slot_s))
            power, source = float(command.q_heat_w or 0.0), "command"
            if is_mpc_setpoint(command) and command.setpoint_c is not None:
                power, state.integral_kh = self.follower.step(
                    state.integral_kh, t_in_c, command.setpoint_c, SLOT_S / 3600
                )
                source = "setpoint"
            elif command.mode == "manual" and command.setpoint_c is not None:
                low = command.setpoint_c - self.thermostat.offset_k
                state.heating = self.thermostat.step(state.heating, t_in_c, low)
                power, source = (self.q_max_w if state.heating else 0.0), "manual"
            state.last_valid_w = power
        elif served == "hold":
            power, source = state.last_valid_w, "hold"
        else:
            if not failed_safe:
                log.warning("no valid command for two slots: local thermostat takes over")
            low = float(self.schedule.band(np.array([slot_s]), self.time_zone)[0][0])
            state.heating = self.thermostat.step(state.heating, t_in_c, low)
            power, source = (self.q_max_w if state.heating else 0.0), "fallback"
            state.fallback_slots += 1
        if source != "setpoint":
            state.integral_kh = 0.0  # a new run of setpoints starts from none
        self.driver.apply(slot_s, power, source)
        state.applied += source in ("command", "setpoint")
        with self._refusals:
            refused, last_refusal = dict(state.refused), state.last_refusal
        self.heartbeat.put(
            json.dumps(
                {
                    "house": self.house,
                    "slot": from_s(slot_s).isoformat(),
                    "q_heat_w": power,
                    "source": source,
                    "setpoint_c": command.setpoint_c if source == "setpoint" and command else None,
                    "fail_safe": source == "fallback",
                    "commands_applied": state.applied,
                    "commands_refused": refused,
                    "last_refusal": last_refusal,
                }
            )
        )

    def _command_for(self, slot_s: int) -> CommandMessage | None:
        """The command of ``slot_s``, waiting up to ``wait_s``.

        A command of an earlier slot is stale and dropped, never applied; one
        of a later slot is kept for its own slot.
        """
        for slot in [s for s in self._early if s < slot_s]:
            del self._early[slot]
        if slot_s in self._early:
            return self._early.pop(slot_s)
        deadline = time.monotonic() + self.wait_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                command = self.commands.get(timeout=remaining)
            except queue.Empty:
                return None
            slot = to_s(command.slot)
            if slot == slot_s and to_s(command.valid_until) > slot_s:
                return command
            if slot > slot_s:
                self._early[slot] = command
        return None


def follower_of(args: Any) -> PIController | None:
    """The thermostat that follows the plan's setpoints, from ``--follower-kp-w-per-k`` and
    ``--follower-ki-w-per-kh`` (None without them: :func:`setpoint_follower`'s gains)."""
    kp = getattr(args, "follower_kp_w_per_k", None)
    ki = getattr(args, "follower_ki_w_per_kh", None)
    if kp is None and ki is None:
        return None
    default = setpoint_follower(args.q_max_w)
    return replace(
        default,
        kp_w_per_k=default.kp_w_per_k if kp is None else kp,
        ki_w_per_kh=default.ki_w_per_kh if ki is None else ki,
    )


def run_gateway(args: Any) -> int:
    from service.bus.zenoh_bus import listening, make_config, open_retrying

    key = load_key(args.key_file)
    config = make_config(args.zenoh_mode, connect=args.zenoh_connect, file=args.zenoh_config)
    with open_retrying(config, f"gateway of {args.house}") as session:
        gateway = Gateway(
            session,
            args.house,
            ZenohActuator(session, f"{args.prefix}/{args.house}/actuator"),
            key=key,
            prefix=args.prefix,
            q_max_w=args.q_max_w,
            wait_s=args.wait_s,
            follower=follower_of(args),
        )
        log.info("gateway of %s up; Zenoh listening on %s", args.house, listening(config))
        gateway.run(stop_after_idle_s=args.idle_exit_s)
        log.info(
            "gateway of %s stops: %d commands applied, %d fail-safe slots",
            args.house,
            gateway.state.applied,
            gateway.state.fallback_slots,
        )
    return 0

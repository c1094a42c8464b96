"""The heat source of a house: electric resistance, or a heat pump with its COP and limit.

The MPC plans heat (``Qh``, kW, the model's input); what the household pays
for is electricity. A source turns one into the other, slot by slot, from
the forecast's outdoor temperature ``Ta``::

    P_el[k] = Qh[k] / COP(Ta[k]),     0 ≤ Qh[k] ≤ Qmax[k] = min(Q_pump(Ta[k]), q_max_w)

*Resistance* (the paper's house): ``COP = 1`` and ``Qmax = q_max_w``, the
radiators' rating.

*A heat pump*: its datasheet's points ``(Ta_i, COP_i, Q_i)`` at one supply
temperature (``datasheet_supply_c``, W35 for the EN 14511 points), the COP
and the thermal limit linear in ``Ta`` between the points and held at the
end points beyond them (clamped, never extrapolated). A supply temperature
``Ts`` other than the datasheet's scales the COP by the ratio of the Carnot
COPs, ``η(Ts) / η(Ts_ds)`` with ``η = (Ts + 273.15) / (Ts − Ta)`` (the
lift floored at :data:`MIN_LIFT_K`): a pump loses some 2.5 % of its COP per
kelvin of supply. The COP is the datasheet's times ``cop_scale``, the one
figure learned from the house's meter (:func:`fit_cop_scale`).

The prior, :func:`heat_pump_prior`: a typical air-to-water pump at W35
(:data:`PRIOR_POINTS`), sized by its nominal heat at A7.

Since the COP of each slot is known from the forecast before the solve,
the objective stays linear in ``Qh`` (:func:`cost_weights`): the problem
is still the paper's QP, with other weights and other bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.core.prices import energy_weights

FloatArray = NDArray[np.float64]

Kind = Literal["resistance", "heat_pump"]
KINDS: Final = ("resistance", "heat_pump")

PRIOR_POINTS: Final = (
    (-15.0, 2.3, 0.70),
    (-7.0, 2.8, 0.80),
    (2.0, 3.6, 0.90),
    (7.0, 4.6, 1.00),
    (12.0, 5.4, 1.05),
)
"""The prior's datasheet, ``(Ta °C, COP, heat as a share of the nominal at A7)`` at W35:
the EN 14511 points A-7, A2, A7 and A12 of a typical inverter air-to-water pump, and
A-15, where its capacity and COP keep falling (cold-climate datasheets give it)."""
DATASHEET_SUPPLY_C: Final = 35.0
"""The supply temperature of the prior's points (W35), °C."""
MIN_LIFT_K: Final = 10.0
"""The least temperature lift of the Carnot ratio (K): no COP runs away as ``Ta → Ts``."""
COP_SCALE_BOUNDS: Final = (0.6, 1.4)
"""How far the learned scale may move the datasheet's COP."""
MIN_FIT_SLOTS: Final = 96
"""The fewest heating slots with a metered electric power before the scale moves off 1."""
MIN_FIT_POWER_W: Final = 50.0
"""A slot counts as heating in the fit when both its heat and electric power exceed this."""


class HeatSourceError(ValueError):
    """A heat source that cannot be: the field and the reason in the message."""


@dataclass(frozen=True, slots=True)
class HeatSource:
    """One house's heat source (module docstring): ``resistance``, or ``heat_pump`` with its
    datasheet points (``t_out_c`` increasing, ``cop`` > 0, ``q_max_kw`` > 0, one per point)."""

    kind: Kind = "resistance"
    t_out_c: tuple[float, ...] = ()
    cop: tuple[float, ...] = ()
    q_max_kw: tuple[float, ...] = ()
    supply_c: float = DATASHEET_SUPPLY_C
    """The supply temperature the pump runs at, °C."""
    datasheet_supply_c: float = DATASHEET_SUPPLY_C
    cop_scale: float = 1.0
    """The learned factor on the datasheet's COP (:func:`fit_cop_scale`)."""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise HeatSourceError(f"kind: expected one of {KINDS}, got {self.kind!r}")
        lo, hi = COP_SCALE_BOUNDS
        if not lo <= self.cop_scale <= hi:
            raise HeatSourceError(f"cop_scale: expected {lo}–{hi}, got {self.cop_scale}")
        if self.kind == "resistance":
            if self.t_out_c or self.cop or self.q_max_kw:
                raise HeatSourceError("t_out_c: a resistance heater has no datasheet points")
            return
        n = len(self.t_out_c)
        if n < 1:
            raise HeatSourceError("t_out_c: a heat pump needs at least one datasheet point")
        for name in ("cop", "q_max_kw"):
            if len(getattr(self, name)) != n:
                raise HeatSourceError(f"{name}: expected {n} values, one per point of t_out_c")
        points = np.array([self.t_out_c, self.cop, self.q_max_kw], dtype=float)
        if not np.isfinite(points).all():
            raise HeatSourceError("t_out_c: the datasheet's points must be finite")
        if n > 1 and np.any(np.diff(points[0]) <= 0):
            raise HeatSourceError("t_out_c: the points' outdoor temperatures must increase")
        if np.any(points[1] < 1.0) or np.any(points[1] > 10.0):
            raise HeatSourceError(f"cop: expected 1–10 at each point, got {list(self.cop)}")
        if np.any(points[2] <= 0.0):
            raise HeatSourceError(f"q_max_kw: expected > 0 at each point, got {self.q_max_kw}")
        for name in ("supply_c", "datasheet_supply_c"):
            value = getattr(self, name)
            if not 20.0 <= value <= 75.0:
                raise HeatSourceError(f"{name}: expected 20–75 °C, got {value}")

    @property
    def is_heat_pump(self) -> bool:
        return self.kind == "heat_pump"

    def cop_at(self, t_out_c: ArrayLike) -> FloatArray:
        """``COP(Ta)`` at each outdoor temperature (°C): 1 for resistance; for a pump the
        datasheet's, interpolated and clamped, times the supply's Carnot ratio and the scale."""
        ta = np.asarray(t_out_c, dtype=float)
        if not self.is_heat_pump:
            return np.ones(ta.shape)
        cop = np.interp(ta, self.t_out_c, self.cop)
        if self.supply_c != self.datasheet_supply_c:
            cop = cop * _carnot(self.supply_c, ta) / _carnot(self.datasheet_supply_c, ta)
        out: FloatArray = np.maximum(cop * self.cop_scale, 1.0)  # never worse than a heater
        return out

    def limit_w(self, t_out_c: ArrayLike, q_max_w: float) -> FloatArray:
        """``Qmax(Ta)`` (W): the radiators' ``q_max_w``, and for a pump at most its thermal
        limit at each outdoor temperature, interpolated and clamped."""
        ta = np.asarray(t_out_c, dtype=float)
        if not self.is_heat_pump:
            return np.full(ta.shape, float(q_max_w))
        out: FloatArray = np.minimum(np.interp(ta, self.t_out_c, self.q_max_kw) * 1e3, q_max_w)
        return out

    def electric_w(self, q_heat_w: ArrayLike, t_out_c: ArrayLike) -> FloatArray:
        """``P_el = Qh / COP(Ta)`` (W), slot by slot."""
        out: FloatArray = np.asarray(q_heat_w, dtype=float) / self.cop_at(t_out_c)
        return out

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"kind": self.kind}
        if self.is_heat_pump:
            out |= {
                "t_out_c": list(self.t_out_c),
                "cop": list(self.cop),
                "q_max_kw": list(self.q_max_kw),
                "supply_c": self.supply_c,
                "datasheet_supply_c": self.datasheet_supply_c,
                "cop_scale": self.cop_scale,
            }
        return out

    @staticmethod
    def from_dict(doc: dict[str, object] | None) -> HeatSource:
        """The source of :meth:`as_dict` (None or ``{}``: resistance); a bad field raises
        :class:`HeatSourceError` naming it."""
        if not doc:
            return RESISTANCE
        unknown = set(doc) - set(HeatSource.__dataclass_fields__)
        if unknown:
            raise HeatSourceError(f"{sorted(unknown)[0]}: not a field of a heat source")

        def points(name: str) -> tuple[float, ...]:
            value = doc.get(name) or ()
            if not isinstance(value, list | tuple):
                raise HeatSourceError(f"{name}: expected a list of numbers")
            return tuple(float(v) for v in value)

        def number(name: str, default: float) -> float:
            value = doc.get(name, default)
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise HeatSourceError(f"{name}: expected a number, got {value!r}")
            return float(value)

        kind = doc.get("kind", "resistance")
        if kind not in KINDS:
            raise HeatSourceError(f"kind: expected one of {KINDS}, got {kind!r}")
        try:
            return HeatSource(
                kind=kind,
                t_out_c=points("t_out_c"),
                cop=points("cop"),
                q_max_kw=points("q_max_kw"),
                supply_c=number("supply_c", DATASHEET_SUPPLY_C),
                datasheet_supply_c=number("datasheet_supply_c", DATASHEET_SUPPLY_C),
                cop_scale=number("cop_scale", 1.0),
            )
        except (TypeError, ValueError) as err:
            if isinstance(err, HeatSourceError):
                raise
            raise HeatSourceError(f"heat_source: {err}") from err


RESISTANCE: Final = HeatSource()
"""Electric resistance: COP 1, the radiators' limit (the paper's house)."""


def heat_pump_prior(nominal_kw: float, supply_c: float = DATASHEET_SUPPLY_C) -> HeatSource:
    """The documented prior (:data:`PRIOR_POINTS`), a pump of ``nominal_kw`` of heat at A7."""
    if not (np.isfinite(nominal_kw) and nominal_kw > 0):
        raise HeatSourceError(f"nominal_kw: expected > 0, got {nominal_kw}")
    ta, cop, share = zip(*PRIOR_POINTS, strict=True)
    return HeatSource(
        kind="heat_pump",
        t_out_c=tuple(ta),
        cop=tuple(cop),
        q_max_kw=tuple(nominal_kw * s for s in share),
        supply_c=supply_c,
    )


def cost_weights(
    price_per_kwh: FloatArray | None, cop: FloatArray | None, slots: int
) -> FloatArray:
    """The weight of a kW of heat in each slot, shape (slots,): ``w[k] / COP[k]``.

    ``w`` the prices' (:func:`~service.core.prices.energy_weights`, ones without prices);
    ``cop`` None is resistance (ones): the paper's objective exactly.
    """
    weights = energy_weights(price_per_kwh, slots)
    return weights if cop is None else weights / cop


@dataclass(frozen=True, slots=True)
class CopFit:
    """What :func:`fit_cop_scale` found: the scale, the slots it used, and whether it moved
    off the prior (enough slots); ``rms_rel`` the fit's relative RMS residual of Qh/P_el."""

    scale: float
    slots: int
    moved: bool
    rms_rel: float | None


def fit_cop_scale(
    source: HeatSource,
    q_heat_w: ArrayLike,
    p_elec_w: ArrayLike,
    t_out_c: ArrayLike,
    *,
    min_slots: int = MIN_FIT_SLOTS,
) -> CopFit:
    """The scale ``s`` on the datasheet's COP curve from metered slots, by least squares.

    Over the slots where heat and electric power are both finite and above
    :data:`MIN_FIT_POWER_W` (the pump heated), the measured COP
    ``r_k = Qh_k / P_el_k`` against the curve's ``c_k = COP(Ta_k)`` at scale 1::

        s = argmin Σ (r_k − s c_k)²  =  Σ r_k c_k / Σ c_k²,   clipped to COP_SCALE_BOUNDS

    With fewer than ``min_slots`` such slots the prior's scale stays (1, or
    the source's own, ``moved`` False). Resistance has nothing to learn.
    """
    q = np.asarray(q_heat_w, dtype=float)
    p = np.asarray(p_elec_w, dtype=float)
    ta = np.asarray(t_out_c, dtype=float)
    if not q.shape == p.shape == ta.shape:
        raise HeatSourceError(
            f"p_elec_w: expected the shape of q_heat_w {q.shape} and t_out_c {ta.shape}, "
            f"got {p.shape}"
        )
    if not source.is_heat_pump:
        return CopFit(1.0, 0, False, None)
    used = np.isfinite(q) & np.isfinite(p) & np.isfinite(ta)
    used &= (np.where(used, q, 0.0) > MIN_FIT_POWER_W) & (np.where(used, p, 0.0) > MIN_FIT_POWER_W)
    count = int(used.sum())
    if count < min_slots:
        return CopFit(source.cop_scale, count, False, None)
    curve = replace(source, cop_scale=1.0).cop_at(ta[used])
    ratio = q[used] / p[used]
    scale = float(np.clip(ratio @ curve / (curve @ curve), *COP_SCALE_BOUNDS))
    rms = float(np.sqrt(np.mean((ratio / (scale * curve) - 1.0) ** 2)))
    return CopFit(scale, count, True, rms)


def refined(source: HeatSource, fit: CopFit) -> HeatSource:
    """``source`` with the scale of ``fit`` where it moved, else unchanged."""
    return replace(source, cop_scale=fit.scale) if fit.moved else source


def _carnot(supply_c: float, t_out_c: FloatArray) -> FloatArray:
    """The Carnot COP of heating at ``supply_c`` from ``t_out_c``, the lift floored."""
    return (supply_c + 273.15) / np.maximum(supply_c - t_out_c, MIN_LIFT_K)

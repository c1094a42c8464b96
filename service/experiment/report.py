"""The experiment's report: the table beside the paper's Table 2, figures, findings."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Any
from zoneinfo import ZoneInfo

import numpy as np

from service.emulator.house import TIME_ZONE

ORDER = ("FullWinter", "PRBSNOV", "PartiallyAdaptive", "FullyAdaptive")
COLOURS = {
    "FullWinter": "tab:blue",
    "PRBSNOV": "tab:orange",
    "PartiallyAdaptive": "tab:green",
    "FullyAdaptive": "tab:red",
    "Thermostat": "tab:gray",
}


LOCAL = ZoneInfo(TIME_ZONE)
TIME_AXIS = f"local time ({TIME_ZONE})"


def _dates(time_s: list[int]) -> list[datetime]:
    """UTC seconds as the house's wall-clock times: the figures' axes are local."""
    return [datetime.fromtimestamp(int(t), tz=LOCAL) for t in time_s]


def _save(fig: Any, out: Path, stem: str) -> str:
    """``stem.png`` for the report and ``stem.svg`` beside it (text kept as text)."""
    fig.savefig(out / f"{stem}.png", dpi=110)
    fig.savefig(out / f"{stem}.svg")
    return f"{stem}.png"


def write_figures(
    out: Path, runs: dict[str, Any], primary: str, modes: tuple[str, ...]
) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.dates as mdates
    import matplotlib.pyplot as plt

    def run_of(name: str) -> dict[str, Any]:
        run: dict[str, Any] = runs[name] if name in runs else runs[f"{name}:{primary}"]
        return run

    plt.rcParams["svg.fonttype"] = "none"
    files = []
    # Fig. 4: the outdoor temperature, then the indoor temperature of the four MPCs and of
    # the household's thermostat against the comfort band.
    panels = (*ORDER, "Thermostat")
    fig, axes = plt.subplots(
        len(panels) + 1,
        1,
        figsize=(12, 12),
        sharex=True,
        gridspec_kw={"height_ratios": [0.8] + [1.0] * len(panels)},
    )
    weather = run_of("Thermostat")
    axes[0].plot(_dates(weather["time_s"]), weather["t_out_c"], color="tab:cyan", lw=0.7)
    axes[0].set_ylabel("outdoor (°C)")
    axes[0].set_title(
        "outdoor temperature (the weather file, as the engine applies it)", fontsize=9
    )
    for ax, name in zip(axes[1:], panels, strict=True):
        run = run_of(name)
        when = _dates(run["time_s"])
        ax.fill_between(
            when, run["t_low_c"], run["t_up_c"], color="0.9", step="post", label="comfort band"
        )
        label = "household thermostat" if name == "Thermostat" else f"{name} MPC"
        ax.plot(when, run["t_in_c"], color=COLOURS[name], lw=0.7, label=label)
        ax.set_ylabel("indoor (°C)")
        ax.set_ylim(14, 26)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].xaxis.set_major_formatter(mdates.DateFormatter("%d %b", tz=LOCAL))
    axes[-1].set_xlabel(TIME_AXIS)
    fig.suptitle(
        "Volume-averaged indoor temperature under the four MPCs and the thermostat "
        "(EnergyPlus house, Oslo)"
    )
    fig.tight_layout()
    files.append(_save(fig, out, "fig4_indoor_temperature"))
    plt.close(fig)

    # Fig. 5: a close-up of four days, temperatures and heating power.
    first, last = run_of("FullWinter")["time_s"][0], run_of("FullWinter")["time_s"][-1]
    close_up_start = min(first + 40 * 86400, max(first, last - 4 * 86400))
    window = (close_up_start, close_up_start + 4 * 86400)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 7), sharex=True)
    for name in (*ORDER, "Thermostat"):
        run = run_of(name)
        t = np.array(run["time_s"])
        inside = (t >= window[0]) & (t < window[1])
        when = _dates(list(t[inside]))
        top.plot(when, np.array(run["t_in_c"])[inside], color=COLOURS[name], lw=1, label=name)
        bottom.step(
            when,
            np.array(run["q_heat_w"])[inside] / 1000,
            where="post",
            color=COLOURS[name],
            lw=0.8,
            label=name,
        )
    ref = run_of("FullWinter")
    t = np.array(ref["time_s"])
    inside = (t >= window[0]) & (t < window[1])
    top.step(
        _dates(list(t[inside])),
        np.array(ref["t_low_c"])[inside],
        where="post",
        color="k",
        ls="--",
        lw=0.8,
        label="lower limit",
    )
    top.set_ylabel("indoor (°C)")
    bottom.set_ylabel("heating (kW)")
    top.legend(loc="upper right", fontsize=8, ncol=3)
    bottom.xaxis.set_major_formatter(mdates.DateFormatter("%d %b %H:%M", tz=LOCAL))
    bottom.set_xlabel(TIME_AXIS)
    fig.suptitle("Close-up: indoor temperature and heating power over four days")
    fig.tight_layout()
    files.append(_save(fig, out, "fig5_closeup"))
    plt.close(fig)

    # Fig. 6: the history of Ai; below, ErrorS of each adaptive controller on a panel of its
    # own (both error modes), against the threshold, with its accepted updates marked.
    adaptive = ("PartiallyAdaptive", "FullyAdaptive")
    fig, axes = plt.subplots(1 + len(adaptive), 1, figsize=(12, 9), sharex=True)
    ceiling = 10.0
    for mode, style in zip(modes, ("-", "--"), strict=False):
        for ax, name in zip(axes[1:], adaptive, strict=True):
            run = runs[f"{name}:{mode}"]
            accepted = [u for u in run["updates"] if u["accepted"]]
            times = [run["time_s"][0]] + [u["time_s"] for u in accepted] + [run["time_s"][-1]]
            values = [run["initial_ai"]] + [u["Ai"] for u in accepted]
            values.append(values[-1])
            axes[0].step(
                _dates(times),
                values,
                where="post",
                ls=style,
                color=COLOURS[name],
                label=f"{name} ({mode})",
            )
            error_s = np.array([np.nan if v is None else v for v in run["error_s"]])
            if np.isfinite(error_s).any():
                ceiling = max(ceiling, float(np.nanpercentile(error_s, 99.5)) * 1.1)
            ax.plot(
                _dates(run["time_s"]),
                error_s,
                ls=style,
                color=COLOURS[name],
                lw=1.0,
                alpha=0.85,
                label=f"ErrorS, {mode} prediction",
            )
            marks = [u["time_s"] for u in accepted]
            ax.plot(
                _dates(marks),
                [5.0] * len(marks),
                "v",
                color=COLOURS[name],
                mec="k",
                ms=7,
                label=f"accepted update ({mode})",
            )
    axes[0].set_ylabel("Ai (m²)")
    axes[0].legend(fontsize=8, loc="upper left")
    for ax, name in zip(axes[1:], adaptive, strict=True):
        ax.axhline(5.0, color="k", lw=1.0, ls=":", label="threshold 5 K")
        ax.set_ylabel(f"ErrorS (K)\n{name}")
        ax.set_ylim(0, ceiling)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", ncol=3)
    axes[-1].xaxis.set_major_formatter(mdates.DateFormatter("%d %b", tz=LOCAL))
    axes[-1].set_xlabel(TIME_AXIS)
    fig.suptitle("Adaptive controllers: effective window area Ai and ErrorS (▼ accepted updates)")
    fig.tight_layout()
    files.append(_save(fig, out, "fig6_ai_and_errors"))
    plt.close(fig)
    return files


def _morning_share(run: dict[str, Any]) -> float:
    """The share of a run's discomfort between 07:00 and 09:00 Oslo time."""
    from service.core.gains import local_hours

    t = np.array(run["time_s"], dtype=np.int64)
    t_in, low, high = (np.array(run[k], dtype=float) for k in ("t_in_c", "t_low_c", "t_up_c"))
    outside = np.maximum(low - t_in, 0) + np.maximum(t_in - high, 0)
    hours = local_hours(t, "Europe/Oslo")
    total = outside.sum()
    return float(outside[(hours >= 7) & (hours < 9)].sum() / total) if total > 0 else 0.0


def write_report(out: Path, results: dict[str, Any], runs: dict[str, Any]) -> None:
    controllers = results["controllers"]
    paper = results["paper_table_2"]
    primary = results["settings"]["primary_error_mode"]
    modes = tuple(results["error_modes"])
    for name in ("PartiallyAdaptive", "FullyAdaptive"):
        for mode in modes:
            runs[f"{name}:{mode}"]["initial_ai"] = results["models"]["FullWinter"]["params"]["Ai"]
    figures = write_figures(out, runs, primary, modes)
    lines = [
        "# The paper's virtual experiment, against an EnergyPlus house",
        "",
        f"Period {results['settings']['period']}, weather {results['settings']['weather']}, "
        f"ErrorS mode of the adaptive rows: `{primary}`; forecasts {results['settings']['forecasts']}. "
        f"Wall time {results['wall_time_s']:.0f} s.",
        "",
        *(
            [
                "The four MPCs ran through `heatmpc serve` (sim clock, SQLite), each a house with "
                "its own EnergyPlus process and gateway over a Zenoh router, read back over REST; "
                "the thermostat ran in process.",
                "",
            ]
            if results["settings"].get("via") == "service"
            else []
        ),
        "| controller | energy (kWh) | discomfort (Kh) | updates | paper energy (kWh) | paper discomfort (Kh) |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for name in (*ORDER, "Thermostat"):
        k = controllers[name]
        p = paper.get(name, {})
        lines.append(
            f"| {name} | {k['energy_kwh']:.1f} | {k['discomfort_kh']:.1f} | {k['parameter_updates']} | "
            f"{p.get('energy_kwh', '–')} | {p.get('discomfort_kh', '–')} |"
        )
    lines += [
        "",
        "Both ErrorS modes for the adaptive controllers:",
        "",
        "| controller | ErrorS mode | energy (kWh) | discomfort (Kh) | updates | re-identifications |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for mode, table in results["error_modes"].items():
        for name, k in table.items():
            lines.append(
                f"| {name} | {mode} | {k['energy_kwh']:.1f} | {k['discomfort_kh']:.1f} | "
                f"{k['parameter_updates']} | {k['reidentifications']} |"
            )
    lines += ["", "## Which findings of the paper hold here", ""]
    fw, pr = controllers["FullWinter"], controllers["PRBSNOV"]
    pa, fa = controllers["PartiallyAdaptive"], controllers["FullyAdaptive"]
    th = controllers["Thermostat"]
    four = (fw, pr, pa, fa)

    def claim(text: str, holds: bool, a: float, b: float, unit: str) -> str:
        gap = a - b
        small = abs(gap) < (0.02 * abs(b) if unit == "kWh" else 2.0)
        note = (
            f" — but the difference, {gap:+.1f} {unit}, is too small to mean much" if small else ""
        )
        return f"- {text}: **{'holds' if holds else 'does not hold'}** ({a:.1f} vs {b:.1f} {unit}){note}."

    lines.append(
        claim(
            "PRBSNOV gives less discomfort than FullWinter",
            pr["discomfort_kh"] < fw["discomfort_kh"],
            pr["discomfort_kh"],
            fw["discomfort_kh"],
            "Kh",
        )
    )
    lines.append(
        claim(
            "PRBSNOV uses more energy than FullWinter",
            pr["energy_kwh"] > fw["energy_kwh"],
            pr["energy_kwh"],
            fw["energy_kwh"],
            "kWh",
        )
    )
    lines.append(
        claim(
            "partial adaptation does not improve much on FullWinter",
            pa["discomfort_kh"] > 0.75 * fw["discomfort_kh"],
            pa["discomfort_kh"],
            fw["discomfort_kh"],
            "Kh",
        )
    )
    best_other = min(fw["discomfort_kh"], pr["discomfort_kh"], pa["discomfort_kh"])
    lines.append(
        claim(
            "full adaptation gives the least discomfort of the four",
            fa["discomfort_kh"] <= best_other,
            fa["discomfort_kh"],
            best_other,
            "Kh",
        )
    )
    most_other = max(fw["energy_kwh"], pr["energy_kwh"], pa["energy_kwh"])
    lines.append(
        claim(
            "full adaptation uses the most energy of the four",
            fa["energy_kwh"] >= most_other,
            fa["energy_kwh"],
            most_other,
            "kWh",
        )
    )
    lines.append(
        claim(
            "FullWinter's discomfort is large (the paper: 534 Kh over the period)",
            fw["discomfort_kh"] > 100.0,
            fw["discomfort_kh"],
            100.0,
            "Kh",
        )
    )
    energies = [k["energy_kwh"] for k in four]
    discomforts = [k["discomfort_kh"] for k in four]
    if th["energy_kwh"] > 0:
        change = 100 * (1 - min(energies) / th["energy_kwh"])
        lines.append(
            f"- Beside the paper: the household's own thermostat used {th['energy_kwh']:.0f} kWh "
            f"with {th['discomfort_kh']:.1f} Kh; the most frugal MPC used "
            f"{abs(change):.0f} % {'less' if change >= 0 else 'more'}."
        )
    fits = {name: m["fit"] for name, m in results["models"].items()}
    refits = {
        mode: sum(k["reidentifications"] for k in table.values())
        for mode, table in results["error_modes"].items()
    }
    morning = _morning_share(runs["FullWinter"])
    reproduced = fw["discomfort_kh"] > 100.0
    lines += [
        "",
        "## Why the numbers differ from the paper's",
        "",
        f"Measured here: the four MPCs lie within {max(energies) - min(energies):.1f} kWh "
        f"({100 * (max(energies) - min(energies)) / max(min(energies), 1e-9):.1f} %) and "
        f"{max(discomforts) - min(discomforts):.1f} Kh of each other; the paper's spread was 90 kWh and "
        f"462 Kh. They used {min(energies):.0f}–{max(energies):.0f} kWh against the paper's 804–894 kWh. "
        + (
            "The large discomfort of the paper's FullWinter MPC is reproduced. "
            if reproduced
            else "The large discomfort of the paper's FullWinter MPC is not reproduced. "
        )
        + f"{morning:.0%} of FullWinter's discomfort here falls between 07:00 and 09:00 local time, "
        "when the house recovers from the night setback (Fig. 5).",
        "",
        "What may explain it, as far as these runs show:",
        "",
        f"- The identified LTI models predict this house closely: 24 h-ahead RMSE on their training data "
        f"{fits['FullWinter']['rmse_24h_c']:.2f} K (FullWinter) and {fits['PRBSNOV']['rmse_24h_c']:.2f} K "
        "(PRBSNOV). The emulated house (four zones with open doors, light timber frame on a concrete "
        "slab) is likely closer to a two-capacity network than the paper's nine-zone IDA ICE house.",
        f"- The controller knows more than a real one: forecasts {results['settings']['forecasts']}, "
        "and the internal gains' schedule known exactly (the SN/TS 3031 profile that both the emulator "
        "and the MPC use). The paper does not say what its MPC knew of the gains.",
        "- The state is corrected every 15 minutes by a Kalman gain from an identified noise model, "
        "from a 0.1 K sensor, so model error costs little more than the 15-minute prediction.",
    ]
    for mode, count in refits.items():
        lines.append(
            f"- ErrorS in `{mode}` mode asked for {count} re-identification(s) over the period."
        )
    lines += [
        "",
        "The adaptive machinery re-fits when ErrorS passes the threshold and keeps a version only "
        "when it predicts better; how much that changes the outcome is the table above.",
    ]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    lines += ["", "## Models", ""]
    for name, model in results["models"].items():
        p = model["params"]
        fit = model["fit"]
        lines.append(
            f"- {name}: Ci {p['Ci']:.3g} kWh/K, Ce {p['Ce']:.3g} kWh/K, UAie {p['UAie']:.3g}, UAea {p['UAea']:.3g}, "
            f"UAinf {p['UAinf']:.3g} kW/K, Ai {p['Ai']:.3g}, Ae {p['Ae']:.3g} m²; RMSE one step "
            f"{fit['rmse_one_step_c']:.3f} K, 24 h {fit['rmse_24h_c']:.3f} K; at a bound: {', '.join(fit['at_bounds']) or 'none'}."
        )
    if "agreement" in results:
        lines += agreement_lines(results["agreement"])
    (out / "report.md").write_text("\n".join(lines) + "\n", encoding="utf-8")


def agreement_lines(agreement: dict[str, Any]) -> list[str]:
    """The comparison with another run (``--compare``), as a section of the report."""
    lines = [
        "",
        f"## Agreement with `{agreement['reference']}`",
        "",
        "Energy (and cost, where both runs have one) within 1 %, discomfort within 5 % or "
        "1 Kh, whichever is larger.",
        "",
        "| controller | energy (kWh) | there | difference | cost | discomfort (Kh) | there | "
        "difference | |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for name, v in agreement["controllers"].items():
        cost = v.get("cost_diff_pct")
        lines.append(
            f"| {name} | {v['energy_kwh'][1]:.1f} | {v['energy_kwh'][0]:.1f} | "
            f"{v['energy_diff_pct']:+.2f} % | {'–' if cost is None else f'{cost:+.2f} %'} | "
            f"{v['discomfort_kh'][1]:.2f} | "
            f"{v['discomfort_kh'][0]:.2f} | {v['discomfort_diff_kh']:+.2f} Kh | "
            f"{'agrees' if v['agrees'] else 'differs'} |"
        )
    return lines

"""The emulated house: a detached two-storey timber house in Oslo, as an EnergyPlus model.

Written for this project after the paper's test house (Yu et al.): about
160 m² of heated floor on two storeys, a light timber frame to the Norwegian
passive-house standard NS 3700, open internal doors, electric radiators of
3220 W in all. Sources and assumptions are in ``docs/house.md``; the
choices that matter to the experiment:

- Four thermal zones (south and north halves of each storey), each with its
  own radiator, windows on all facades (27 m², 10.4 m² facing south) and
  air mixing through the open doors and the stairwell, so that the volume-
  averaged temperature is not one node's.
- Envelope: walls U ≈ 0.12, roof U ≈ 0.09, slab on ground U ≈ 0.08 W/m²K,
  windows U 0.8 W/m²K (g 0.5); infiltration 0.07 ACH; balanced ventilation
  0.35 ACH with 80 % heat recovery (0.07 ACH of outdoor air in effect). A
  concrete slab and furniture give the house a thermal mass the 3R2C model
  lumps into two capacities.
- Internal gains after SN/TS 3031:2016 for a dwelling: lighting 1.95 W/m²
  and appliances 1.80 W/m² from 07:00 to 23:00, occupants 1.50 W/m² around
  the clock, in the model's local standard time.
- Occupants air the house: 2 ACH of outdoor air in a room above 25 °C
  (a passive house overheats in the spring sun otherwise).
- The radiators are ``OtherEquipment`` (30 % radiant) whose power the
  controller sets through the API; their schedule is off, so nothing else
  heats the house.

The same generator builds other houses on the same plan from an
:class:`Envelope` (materials, constructions, glazing) and the air and
radiator figures of :class:`HouseSpec`; :data:`HOUSES` names them:
``passive`` (the default, above) and ``brick1970``, a 1970s cavity-brick
house with concrete floors: heavier, insulated to the 1969 building code
(walls U ≈ 0.34, roof ≈ 0.26, slab ≈ 0.55, double glazing U 2.7, g 0.7),
leaky (0.35 ACH) with natural ventilation (0.25 ACH, no heat recovery) and
12 kW of radiators.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import date

from service.core.gains import GainsProfile

TIME_ZONE = "Europe/Oslo"  # the houses' clock: their gains, comfort band and reports
X, Y, H = 10.0, 8.0, 2.7
YMID = 4.0
ZONES: dict[str, tuple[float, float, float, float]] = {
    "GF_S": (0.0, YMID, 0.0, H),
    "GF_N": (YMID, Y, 0.0, H),
    "UF_S": (0.0, YMID, H, 2 * H),
    "UF_N": (YMID, Y, H, 2 * H),
}
FLOOR_AREA_M2 = 2 * X * Y


Material = tuple[str, str, float, float, float, float]
"""name, roughness, thickness m, k W/mK, density kg/m³, cp J/kgK."""

PASSIVE_MATERIALS: tuple[Material, ...] = (
    ("WoodCladding", "MediumRough", 0.022, 0.13, 500, 1600),
    ("WallInsulation", "MediumRough", 0.340, 0.042, 60, 1000),  # timber frame, studs included
    ("Gypsum", "Smooth", 0.0125, 0.25, 900, 1000),
    ("OSB", "MediumSmooth", 0.018, 0.13, 600, 1700),
    ("RoofInsulation", "MediumRough", 0.450, 0.042, 40, 1000),
    ("RoofMembrane", "Rough", 0.005, 0.20, 1100, 1500),
    ("EPS", "MediumRough", 0.450, 0.036, 20, 1450),
    ("ConcreteSlab", "MediumRough", 0.100, 1.70, 2300, 900),
    ("Parquet", "Smooth", 0.014, 0.14, 650, 1600),
    ("FloorWool", "MediumRough", 0.200, 0.040, 30, 1000),
    ("Chipboard", "MediumSmooth", 0.022, 0.13, 650, 1700),
    ("PartitionWool", "MediumRough", 0.070, 0.040, 30, 1000),
    ("FurnitureWood", "MediumSmooth", 0.025, 0.13, 600, 1600),
)
PASSIVE_CONSTRUCTIONS: dict[str, tuple[str, ...]] = {  # layers from outside in
    "ExtWall": ("WoodCladding", "WallInsulation", "Gypsum"),
    "Roof": ("RoofMembrane", "OSB", "RoofInsulation", "Gypsum"),
    "SlabOnGround": ("EPS", "ConcreteSlab", "Parquet"),
    "IntFloor": ("Gypsum", "FloorWool", "Chipboard"),
    "IntFloor_Rev": ("Chipboard", "FloorWool", "Gypsum"),
    "Partition": ("Gypsum", "PartitionWool", "Gypsum"),
    "Furniture": ("FurnitureWood",),
}


@dataclass(frozen=True, slots=True)
class Envelope:
    """What the house is built of: materials, constructions by role, and its glazing."""

    materials: tuple[Material, ...] = PASSIVE_MATERIALS
    constructions: dict[str, tuple[str, ...]] = field(
        default_factory=lambda: dict(PASSIVE_CONSTRUCTIONS)
    )
    window_u_w_m2k: float = 0.8
    window_g: float = 0.50
    window_vt: float = 0.70


@dataclass(frozen=True, slots=True)
class HouseSpec:
    q_max_w: float = 3220.0
    infiltration_ach: float = 0.07
    ventilation_ach: float = 0.35
    heat_recovery: float = 0.80
    door_flow_m3s: float = 0.05
    stair_flow_m3s: float = 0.08
    gains: GainsProfile = field(default_factory=lambda: GainsProfile(floor_area_m2=FLOOR_AREA_M2))
    airing_above_c: float = 25.0
    airing_ach: float = 2.0
    latitude_deg: float = 59.9422
    longitude_deg: float = 10.72
    utc_offset_h: float = 1.0
    radiator_share: dict[str, float] = field(default_factory=lambda: {zone: 0.25 for zone in ZONES})
    envelope: Envelope = field(default_factory=Envelope)
    south_window_width_m: float = 4.0
    """Each south zone's window, 1.3 m high, centred on the 10 m facade (at most 9.6 m)."""

    def __post_init__(self) -> None:
        if not 0 < self.south_window_width_m <= X - 0.4:
            raise ValueError(
                f"south_window_width_m: expected 0 < width <= {X - 0.4:g} m, "
                f"got {self.south_window_width_m!r}"
            )


BRICK_1970 = HouseSpec(
    q_max_w=12000.0,
    infiltration_ach=0.35,
    ventilation_ach=0.25,
    heat_recovery=0.0,
    envelope=Envelope(
        materials=(
            ("Brick", "Rough", 0.108, 0.84, 1800, 800),
            ("CavityWool", "MediumRough", 0.100, 0.040, 30, 1000),
            ("Plaster", "Smooth", 0.013, 0.50, 1300, 1000),
            ("OSB", "MediumSmooth", 0.018, 0.13, 600, 1700),
            ("Gypsum", "Smooth", 0.0125, 0.25, 900, 1000),
            ("RoofInsulation", "MediumRough", 0.150, 0.042, 40, 1000),
            ("RoofMembrane", "Rough", 0.005, 0.20, 1100, 1500),
            ("EPS", "MediumRough", 0.050, 0.036, 20, 1450),
            ("ConcreteSlab", "MediumRough", 0.150, 1.70, 2300, 900),
            ("ConcreteDeck", "MediumRough", 0.160, 1.70, 2300, 900),
            ("Parquet", "Smooth", 0.014, 0.14, 650, 1600),
            ("FurnitureWood", "MediumSmooth", 0.025, 0.13, 600, 1600),
        ),
        constructions={
            "ExtWall": ("Brick", "CavityWool", "Brick", "Plaster"),
            "Roof": ("RoofMembrane", "OSB", "RoofInsulation", "Gypsum"),
            "SlabOnGround": ("EPS", "ConcreteSlab", "Parquet"),
            "IntFloor": ("Plaster", "ConcreteDeck", "Parquet"),
            "IntFloor_Rev": ("Parquet", "ConcreteDeck", "Plaster"),
            "Partition": ("Plaster", "Brick", "Plaster"),
            "Furniture": ("FurnitureWood",),
        },
        window_u_w_m2k=2.7,
        window_g=0.70,
        window_vt=0.78,
    ),
)
HOUSES: dict[str, HouseSpec] = {"passive": HouseSpec(), "brick1970": BRICK_1970}
"""The named houses of the emulator (``--house NAME``)."""


Point = tuple[float, float, float]


def rect(face: str, a0: float, a1: float, b0: float, b1: float, c: float) -> list[Point]:
    """Rectangle vertices (UpperLeftCorner, counterclockwise seen from outside).
    face: outward normal '+x','-x','+y','-y','+z','-z'.
    walls: (a0,a1) horizontal extent, (b0,b1) z extent, c = plane coordinate.
    floors/roofs: (a0,a1) x extent, (b0,b1) y extent, c = z."""
    if face == "-y":  # south-facing, seen from south: +x to the right
        return [(a0, c, b1), (a0, c, b0), (a1, c, b0), (a1, c, b1)]
    if face == "+y":  # north-facing, seen from north: +x to the left
        return [(a1, c, b1), (a1, c, b0), (a0, c, b0), (a0, c, b1)]
    if face == "+x":  # east-facing, seen from east: +y to the right
        return [(c, a0, b1), (c, a0, b0), (c, a1, b0), (c, a1, b1)]
    if face == "-x":  # west-facing, seen from west: +y to the left
        return [(c, a1, b1), (c, a1, b0), (c, a0, b0), (c, a0, b1)]
    if face == "+z":  # roof/ceiling, counterclockwise from above
        return [(a0, b1, c), (a0, b0, c), (a1, b0, c), (a1, b1, c)]
    if face == "-z":  # floor, clockwise from above
        return [(a1, b1, c), (a1, b0, c), (a0, b0, c), (a0, b1, c)]
    raise ValueError(face)


def newell(v: list[Point]) -> list[float]:
    n = [0.0, 0.0, 0.0]
    for i in range(len(v)):
        x1, y1, z1 = v[i]
        x2, y2, z2 = v[(i + 1) % len(v)]
        n[0] += (y1 - y2) * (z1 + z2)
        n[1] += (z1 - z2) * (x1 + x2)
        n[2] += (x1 - x2) * (y1 + y2)
    return n


def check(face: str, v: list[Point]) -> None:
    n = newell(v)
    ax = {"x": 0, "y": 1, "z": 2}[face[1]]
    sgn = 1 if face[0] == "+" else -1
    if not (n[ax] * sgn > 0 and all(abs(n[i]) < 1e-9 for i in range(3) if i != ax)):
        raise ValueError(f"surface {v} does not face {face} (normal {n})")


def obj(kind: str, *fields: object) -> str:
    s = kind + ",\n"
    for i, f in enumerate(fields):
        sep = ";" if i == len(fields) - 1 else ","
        s += f"    {f}{sep}\n"
    return s + "\n"


def surf(
    name: str,
    stype: str,
    cons: str,
    zone: str,
    obc: str,
    obc_obj: str,
    face: str,
    verts: list[Point],
) -> str:
    check(face, verts)
    sun = "SunExposed" if obc == "Outdoors" else "NoSun"
    wind = "WindExposed" if obc == "Outdoors" else "NoWind"
    flds: list[object] = [
        name,
        stype,
        cons,
        zone,
        "",
        obc,
        obc_obj,
        sun,
        wind,
        "autocalculate",
        len(verts),
    ]
    for p in verts:
        flds += [f"{p[0]:.3f}", f"{p[1]:.3f}", f"{p[2]:.3f}"]
    return obj("BuildingSurface:Detailed", *flds)


def window(
    name: str, wall: str, face: str, a0: float, a1: float, b0: float, b1: float, c: float
) -> str:
    verts = rect(face, a0, a1, b0, b1, c)
    check(face, verts)
    flds: list[object] = [name, "Window", "Win_U08", wall, "", "autocalculate", "", 1, 4]
    for p in verts:
        flds += [f"{p[0]:.3f}", f"{p[1]:.3f}", f"{p[2]:.3f}"]
    return obj("FenestrationSurface:Detailed", *flds)


def house_idf(spec: HouseSpec, begin: date, end: date, timesteps_per_hour: int = 12) -> str:
    """The EnergyPlus input of the house over the run period ``begin``–``end`` (inclusive)."""
    o = [
        obj("Version", "25.2"),
        obj("SimulationControl", "No", "No", "No", "No", "Yes", "No", 1),
        obj("Building", "heatmpc_house", 0, "Suburbs", 0.04, 0.4, "FullExterior", 25, 6),
        obj("Timestep", timesteps_per_hour),
        obj(
            "GlobalGeometryRules",
            "UpperLeftCorner",
            "Counterclockwise",
            "World",
            "Relative",
            "Relative",
        ),
        obj(
            "Site:Location",
            "Oslo Blindern",
            spec.latitude_deg,
            spec.longitude_deg,
            spec.utc_offset_h,
            96.6,
            "No",
        ),
        # Under the slab of a heated house, not undisturbed soil.
        obj("Site:GroundTemperature:BuildingSurface", 8, 7, 7, 7, 8, 10, 11, 12, 12, 11, 10, 9),
        obj(
            "RunPeriod",
            "run",
            begin.month,
            begin.day,
            begin.year,
            end.month,
            end.day,
            end.year,
            "",
            "Yes",
            "No",
            "No",
            "Yes",
            "Yes",
            "No",
            "Hour24",
        ),
        obj("ScheduleTypeLimits", "Fraction", 0, 1, "Continuous", "Dimensionless"),
        obj("Schedule:Constant", "AlwaysOn", "Fraction", 1),
        obj("Schedule:Constant", "AlwaysOff", "Fraction", 0),
        obj(
            "Schedule:Compact",
            "Daytime",
            "Fraction",
            "Through: 12/31",
            "For: AllDays",
            f"Until: {spec.gains.day_start_h:02d}:00",
            0.0,
            f"Until: {spec.gains.day_end_h:02d}:00",
            1.0,
            "Until: 24:00",
            0.0,
        ),
    ]
    envelope = spec.envelope
    o += [obj("Material", *m, 0.9, 0.6, 0.6) for m in envelope.materials]
    o.append(
        obj(
            "WindowMaterial:SimpleGlazingSystem",
            "Glazing",
            envelope.window_u_w_m2k,
            envelope.window_g,
            envelope.window_vt,
        )
    )
    o += [obj("Construction", name, *layers) for name, layers in envelope.constructions.items()]
    o.append(obj("Construction", "Win_U08", "Glazing"))
    outdoor_ach = round(spec.infiltration_ach, 4)
    balanced_ach = round(spec.ventilation_ach * (1 - spec.heat_recovery), 4)
    zone_area = X * (Y / 2)
    for z, (y0, y1, z0, z1) in ZONES.items():
        o.append(
            obj(
                "Zone",
                z,
                0,
                0,
                0,
                0,
                1,
                1,
                "autocalculate",
                "autocalculate",
                "autocalculate",
                "",
                "",
                "Yes",
            )
        )
        ground, south = z.startswith("GF"), z.endswith("_S")
        o.append(
            surf(
                f"{z}_WallW",
                "Wall",
                "ExtWall",
                z,
                "Outdoors",
                "",
                "-x",
                rect("-x", y0, y1, z0, z1, 0.0),
            )
        )
        o.append(
            surf(
                f"{z}_WallE",
                "Wall",
                "ExtWall",
                z,
                "Outdoors",
                "",
                "+x",
                rect("+x", y0, y1, z0, z1, X),
            )
        )
        o.append(
            window(f"{z}_WinW", f"{z}_WallW", "-x", y0 + 1.4, y0 + 2.6, z0 + 0.9, z0 + 2.2, 0.0)
        )
        o.append(window(f"{z}_WinE", f"{z}_WallE", "+x", y0 + 1.4, y0 + 2.6, z0 + 0.9, z0 + 2.2, X))
        if south:
            o.append(
                surf(
                    f"{z}_WallS",
                    "Wall",
                    "ExtWall",
                    z,
                    "Outdoors",
                    "",
                    "-y",
                    rect("-y", 0, X, z0, z1, 0.0),
                )
            )
            half = spec.south_window_width_m / 2
            o.append(
                window(
                    f"{z}_WinS",
                    f"{z}_WallS",
                    "-y",
                    X / 2 - half,
                    X / 2 + half,
                    z0 + 0.9,
                    z0 + 2.2,
                    0.0,
                )
            )
            o.append(
                surf(
                    f"{z}_PartN",
                    "Wall",
                    "Partition",
                    z,
                    "Surface",
                    f"{z[:2]}_N_PartS",
                    "+y",
                    rect("+y", 0, X, z0, z1, YMID),
                )
            )
        else:
            o.append(
                surf(
                    f"{z}_WallN",
                    "Wall",
                    "ExtWall",
                    z,
                    "Outdoors",
                    "",
                    "+y",
                    rect("+y", 0, X, z0, z1, Y),
                )
            )
            o.append(window(f"{z}_WinN", f"{z}_WallN", "+y", 4.2, 5.8, z0 + 0.9, z0 + 2.2, Y))
            o.append(
                surf(
                    f"{z}_PartS",
                    "Wall",
                    "Partition",
                    z,
                    "Surface",
                    f"{z[:2]}_S_PartN",
                    "-y",
                    rect("-y", 0, X, z0, z1, YMID),
                )
            )
        if ground:
            o.append(
                surf(
                    f"{z}_Floor",
                    "Floor",
                    "SlabOnGround",
                    z,
                    "Ground",
                    "",
                    "-z",
                    rect("-z", 0, X, y0, y1, z0),
                )
            )
            o.append(
                surf(
                    f"{z}_Ceil",
                    "Ceiling",
                    "IntFloor_Rev",
                    z,
                    "Surface",
                    f"UF{z[2:]}_Floor",
                    "+z",
                    rect("+z", 0, X, y0, y1, z1),
                )
            )
        else:
            o.append(
                surf(
                    f"{z}_Floor",
                    "Floor",
                    "IntFloor",
                    z,
                    "Surface",
                    f"GF{z[2:]}_Ceil",
                    "-z",
                    rect("-z", 0, X, y0, y1, z0),
                )
            )
            o.append(
                surf(
                    f"{z}_Roof",
                    "Roof",
                    "Roof",
                    z,
                    "Outdoors",
                    "",
                    "+z",
                    rect("+z", 0, X, y0, y1, z1),
                )
            )
        o.append(obj("InternalMass", f"{z}_Furniture", "Furniture", z, "", 30.0))
        # Internal gains after SN/TS 3031 (design levels per zone).
        o.append(
            obj(
                "Lights",
                f"{z}_Lights",
                z,
                "Daytime",
                "LightingLevel",
                spec.gains.lighting_w_m2 * zone_area,
                "",
                "",
                0,
                0.4,
                0.2,
                1.0,
                "Lights",
            )
        )
        o.append(
            obj(
                "ElectricEquipment",
                f"{z}_Appliances",
                z,
                "Daytime",
                "EquipmentLevel",
                spec.gains.appliances_w_m2 * zone_area,
                "",
                "",
                0,
                0.3,
                0,
                "Appliances",
            )
        )
        o.append(
            obj(
                "ElectricEquipment",
                f"{z}_Occupants",
                z,
                "AlwaysOn",
                "EquipmentLevel",
                spec.gains.occupants_w_m2 * zone_area,
                "",
                "",
                0,
                0.3,
                0,
                "Occupants",
            )
        )
        o.append(
            obj(
                "OtherEquipment",
                f"{z}_Radiator",
                "Electricity",
                z,
                "AlwaysOff",
                "EquipmentLevel",
                spec.q_max_w * spec.radiator_share[z],
                "",
                "",
                0,
                0.3,
                0,
                0,
                "Radiators",
            )
        )
        o.append(
            obj(
                "ZoneInfiltration:DesignFlowRate",
                f"{z}_Infiltration",
                z,
                "AlwaysOn",
                "AirChanges/Hour",
                "",
                "",
                "",
                outdoor_ach,
                1,
                0,
                0,
                0,
                "Outdoor",
            )
        )
        o.append(
            obj(
                "ZoneVentilation:DesignFlowRate",
                f"{z}_Ventilation",
                z,
                "AlwaysOn",
                "AirChanges/Hour",
                "",
                "",
                "",
                balanced_ach,
                "Balanced",
                0,
                1,
                1,
                0,
                0,
                0,
                -100,
                "",
                100,
                "",
                -100,
                "",
                -100,
                "",
                100,
                "",
                40,
                "Outdoor",
            )
        )
        # Occupants open windows when a room passes the airing temperature.
        o.append(
            obj(
                "ZoneVentilation:DesignFlowRate",
                f"{z}_Airing",
                z,
                "AlwaysOn",
                "AirChanges/Hour",
                "",
                "",
                "",
                spec.airing_ach,
                "Natural",
                0,
                1,
                1,
                0,
                0,
                0,
                spec.airing_above_c,
                "",
                100,
                "",
                -100,
                "",
                -100,
                "",
                100,
                "",
                40,
                "Outdoor",
            )
        )
    doors = [
        ("GF_S", "GF_N", spec.door_flow_m3s),
        ("UF_S", "UF_N", spec.door_flow_m3s),
        ("GF_S", "UF_S", spec.stair_flow_m3s),
    ]
    for a, b, flow in doors:
        for receiving, source in ((a, b), (b, a)):
            # A temperature-difference threshold of 0: always open.
            o.append(
                obj(
                    "ZoneCrossMixing",
                    f"Mix_{source}_{receiving}",
                    receiving,
                    "AlwaysOn",
                    "Flow/Zone",
                    flow,
                    "",
                    "",
                    "",
                    source,
                    0,
                )
            )
    o.append(obj("OutputControl:Files", *(["No"] * 33)))
    return "".join(o)

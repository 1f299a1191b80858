"""Highway scenes as parameters (docs/reference.md §2 "SUMO simulation"): geometry, demand and fleet.

A scene is data, not XML: ``network.py`` turns it into plain-XML nodes/edges/connections and
``demand.py`` into Poisson routes. Coordinates are the study area's: y (m) along the direction of
travel, 0 at the study area's upstream end; x (m) lateral, growing to the right of travel away from
the median (NGSIM Local_X). Lane numbering is NGSIM's: lane 1 is the median (leftmost) lane.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from trajpool.registry import Registry

MPH = 0.44704  # m/s per mph


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vType of the fleet: size (m), dynamics (m/s²), headway ``tau`` (s), speed spread.

    ``vclass`` is NGSIM's (1 motorcycle, 2 auto, 3 truck); ``sumo_class`` SUMO's vClass. ``share`` is
    the fraction of the fleet (the shares of a fleet are normalised). Lane-change attributes are
    SUMO's (``lcStrategic``, ``lcSpeedGain``, ``lcKeepRight``, ``lcCooperative``, ``lcSigma``, …).
    """

    name: str
    share: float
    vclass: int
    sumo_class: str
    length: float
    width: float
    accel: float
    decel: float
    tau: float
    max_speed: float  # m/s
    speed_factor: str  # SUMO distribution, e.g. "normc(1.0,0.1,0.75,1.3)"
    sigma: float = 0.5  # Krauss driver imperfection
    min_gap: float = 2.0
    max_speed_lat: float = 1.0  # m/s, sub-lane model
    lc: tuple[tuple[str, str], ...] = ()


def _car(name: str, share: float, length: float, width: float, accel: float, tau: float,
         lc_speed_gain: str = "2.5", sumo_class: str = "passenger") -> VehicleType:
    return VehicleType(name, share, 2, sumo_class, length, width, accel, 3.5, tau, 40.0,
                       "normc(1.0,0.1,0.75,1.3)", 0.5, 2.0, 1.0,
                       (("lcStrategic", "1.0"), ("lcSpeedGain", lc_speed_gain), ("lcKeepRight", "0.3"),
                        ("lcCooperative", "0.8"), ("lcSigma", "0.15"), ("lcAssertive", "1.3"),
                        # US rules: passing on the right is allowed, and drivers do it
                        ("lcSpeedGainRight", "1.0"), ("lcImpatience", "0.5")))


FLEET: tuple[VehicleType, ...] = (
    _car("car_small", 0.30, 4.2, 1.75, 2.8, 1.3, "3.0"),
    _car("car", 0.31, 4.7, 1.85, 2.6, 1.3),
    _car("suv", 0.22, 5.1, 2.0, 2.3, 1.4, "2.0"),
    _car("pickup", 0.10, 5.7, 2.05, 2.2, 1.45, "1.6"),
    VehicleType("truck", 0.025, 3, "truck", 9.5, 2.45, 1.3, 3.0, 1.6, 29.0, "normc(0.95,0.05,0.8,1.1)",
                0.4, 2.5, 0.8, (("lcStrategic", "1.0"), ("lcSpeedGain", "0.3"), ("lcKeepRight", "1.0"),
                                ("lcCooperative", "1.0"), ("lcSigma", "0.05"), ("lcAssertive", "1.0"))),
    VehicleType("semi", 0.025, 3, "truck", 16.5, 2.55, 1.0, 3.0, 1.7, 27.0, "normc(0.92,0.05,0.8,1.05)",
                0.4, 3.0, 0.7, (("lcStrategic", "1.0"), ("lcSpeedGain", "0.2"), ("lcKeepRight", "1.0"),
                                ("lcCooperative", "1.0"), ("lcSigma", "0.05"), ("lcAssertive", "1.0"))),
    VehicleType("motorcycle", 0.02, 1, "motorcycle", 2.2, 0.8, 4.5, 5.0, 1.0, 45.0,
                "normc(1.1,0.12,0.8,1.4)", 0.4, 1.5, 1.5,
                (("lcStrategic", "1.0"), ("lcSpeedGain", "2.0"), ("lcKeepRight", "0.2"),
                 ("lcCooperative", "0.5"), ("lcSigma", "0.3"), ("lcAssertive", "2.0"))),
)


@dataclass(frozen=True)
class Scene:
    """A straight freeway study area with an on-ramp lane and optionally an auxiliary lane + off-ramp.

    Layout along y (study coordinates, m): an unrecorded approach of ``upstream_length``; the study
    area [0, ``study_length``); inside it the on-ramp lane (``ramp_lane``) runs beside the rightmost
    lane for ``ramp_lane_length`` and then ends (vehicles must merge left); with an auxiliary lane
    (``aux_lane``) that lane starts at y=0 and ends at ``aux_end`` where it becomes the off-ramp
    (``offramp_lane``); downstream of the study area an unrecorded, slower and narrower bottleneck
    (``bottleneck_lanes`` lanes at ``bottleneck_speed``) makes the queue that congests the study area.
    Flows are veh/h at demand scale 1.
    """

    name: str
    location: str
    lane_roles: dict[int, str]
    mainline_lanes: int
    study_length: float
    ramp_lane: int
    ramp_lane_length: float
    aux_lane: int | None = None
    aux_end: float | None = None
    offramp_lane: int | None = None
    hov_lane: int | None = None
    hov_share: float = 0.0  # share of cars that may use the HOV lane
    lane_width: float = 3.66  # 12 ft
    speed: float = 65 * MPH
    ramp_speed: float = 45 * MPH
    upstream_length: float = 300.0
    gap_length: float = 150.0  # between the study area and the bottleneck, recorded: no
    bottleneck_length: float = 300.0
    bottleneck_lanes: int | None = None  # None: as many as the mainline (a speed-only bottleneck)
    bottleneck_speed: float = 30 * MPH
    mainline_flow: float = 8000.0
    ramp_flow: float = 1000.0
    exit_share_mainline: float = 0.08  # of mainline vehicles taking the off-ramp
    exit_share_ramp: float = 0.25  # of on-ramp vehicles taking the off-ramp
    warmup: float = 180.0  # s simulated before recording starts
    global_offset_ft: tuple[float, float] = (0.0, 0.0)  # Global_X/Y = Local_X/Y + offset (ft)
    start_epoch_ms: int = 0  # Global_Time of frame 1
    fleet: tuple[VehicleType, ...] = field(default=FLEET)

    @property
    def recorded_lanes(self) -> tuple[int, ...]:
        return tuple(sorted(self.lane_roles))


SCENES: Registry[Scene] = Registry("scene")

SCENES.register("us101", Scene(
    name="us101", location="us101",
    lane_roles={1: "mainline", 2: "mainline", 3: "mainline", 4: "mainline", 5: "mainline",
                6: "auxiliary", 7: "onramp", 8: "offramp"},
    mainline_lanes=5, study_length=640.0, ramp_lane=7, ramp_lane_length=130.0,
    aux_lane=6, aux_end=440.0, offramp_lane=8,
    mainline_flow=7800.0, ramp_flow=1300.0, bottleneck_speed=18 * MPH,
    # US-101 (Hollywood Freeway) study area, State Plane-like offsets; 2005-06-15 07:50 PDT
    global_offset_ft=(6451000.0, 1872000.0), start_epoch_ms=1118847000000,
))

SCENES.register("i80", Scene(
    name="i80", location="i80",
    lane_roles={1: "hov", 2: "mainline", 3: "mainline", 4: "mainline", 5: "mainline", 6: "mainline",
                7: "onramp"},
    mainline_lanes=6, study_length=500.0, ramp_lane=7, ramp_lane_length=200.0,
    hov_lane=1, hov_share=0.2,
    mainline_flow=8400.0, ramp_flow=900.0, bottleneck_speed=15 * MPH,
    exit_share_mainline=0.0, exit_share_ramp=0.0,
    # I-80 (Emeryville) study area; 2005-04-13 16:00 PDT
    global_offset_ft=(6042000.0, 2133000.0), start_epoch_ms=1113433200000,
))

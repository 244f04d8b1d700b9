"""The run configuration: one frozen dataclass, GMapping's parameter names and defaults.

Read from TOML (``--config``), every field also a CLI option of the same name (``--linearUpdate 0.5``).
An unknown key is an error naming the key and the nearest known one. The effective config (with maxRange
and maxUrange filled in from the log) is written beside the results as ``config.toml``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, fields

from rbpf.errors import ConfigError
from rbpf.odometry import SOURCES

try:  # Python 3.11+
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - 3.10
    import tomli as _toml


@dataclass(frozen=True)
class Config:
    # filter
    particles: int = 30
    seed: int = 0
    # map
    delta: float = 0.05                 # cell size (m)
    maxRange: float | None = None       # readings at or above: no return (from the log when not set)
    maxUrange: float | None = None      # rays are cut here (from the log when not set)
    # scan matcher (GMapping names)
    sigma: float = 0.05                 # hill-climb score exp(-d^2 / (2 sigma^2)), a std. dev. (m), annealed
    kernelSize: int = 1                 # cells searched around each beam end point
    lstep: float = 0.05                 # initial linear step of the hill climb (m)
    astep: float = 0.05                 # initial angular step (rad)
    iterations: int = 5                 # step halvings
    coarseSkip: int = 0                 # hill climb: while the score is smoothed, one beam in coarseSkip + 1
                                        # (3: matching a quarter faster, but a stretch can misalign: off by
                                        # default; part of the many-particles options, docs/design.md)
    fitIterations: int = 0              # > 0: the climb's last rounds replaced by at most this many passes of
                                        # a reweighted least-squares fit to the mode (0: GMapping's climb);
    fitFrom: int = 2                    # the fit taking over after this many of the climb's step halvings
                                        # (10 / 2: matching about 2x faster, a little less accurate than the
                                        # climb: docs/design.md)
    lsigma: float = 0.075               # likelihood: -d^2 / lsigma per beam (GMapping's form)
    ogain: float = 3.0                  # weights smoothed: exp((w - wmax) / (ogain * 30)), any particle count
    lskip: int = 0                      # use one beam in lskip + 1 for matching
    fullnessThreshold: float = 0.1      # a cell with hits / visits above this is occupied for matching
    # motion model (odometry model, Probabilistic Robotics 5.4)
    srr: float = 0.1                    # translation error from translation
    srt: float = 0.2                    # rotation error from translation (as GMapping's code applies it)
    str: float = 0.1                    # translation error from rotation (as GMapping's code applies it)
    stt: float = 0.2                    # rotation error from rotation
    motionModel: str = "local"          # "local": robot-frame Gaussian; "pr": (rot1, trans, rot2)
    # update gating
    linearUpdate: float = 1.0
    angularUpdate: float = 0.5
    temporalUpdate: float = -1.0
    # resampling
    resampleThreshold: float = 0.5
    # improved proposal (Grisetti, Stachniss, Burgard 2007)
    minimumScore: float = 0.0
    matchGate: float = 8.0              # a scan-match mode beyond this many motion-model sigmas fails (0: off)
    llsamplerange: float = 0.01
    llsamplestep: float = 0.01
    lasamplerange: float = 0.005
    lasamplestep: float = 0.005
    proposalRematch: bool = False       # the proposal's grid: every beam's nearest mean hit point kept from the
                                        # mode (one search a beam), or (true) found anew at each pose, as GMapping
                                        # (27 searches a beam; as accurate, 7x slower: docs/design.md)
    # inverse sensor model (log-odds)
    lOcc: float = 0.85
    lFree: float = -0.4
    lPrior: float = 0.0
    lMin: float = -2.0
    lMax: float = 3.5
    noHitStop: bool = True              # a no-return ray clears no log-odds past the first occupied cell
    particleRays: float = math.inf      # the particles' maps: every ray traced whole (inf), or only the hits'
                                        # rays, each from this far (m) before its end (0: the end cells alone)
    mapModel: str = "logodds"           # final map: "logodds" or "counting" (hits / visits)
    odomSource: str = "line"            # CARMEN: "line" (the laser lines' own odometry; "auto" = "line"),
                                        # "odom" (ODOM lines interpolated at each scan's time)
    odomReverseFix: bool = True         # CARMEN: odometry advancing while ODOM's velocity is < 0 is mirrored
    odomLag: float | None = None        # CARMEN / bags: the scan at time t takes the odometry at t + odomLag (s);
                                        # measured from the log's turns when not set (rbpf.lag), 0: as logged
    odomJump: float = 2.0               # odometry steps longer than this (m) between scans are cut out (0: off)
    refineScans: bool = True            # trajectory.txt: every scan matched against the final map from its
                                        # composed pose, then against the map of all scans at their refined
                                        # poses (the composed poses: trajectory.online.txt)
    loopClosure: bool = True            # the best path's updates as a pose graph, closed where the robot returns
                                        # (rbpf.loops), before the final map and the refinement
    tileShift: int = 5                  # tiles of 2**tileShift cells a side
    # motion input
    odometry: str = "wheel"             # "wheel" (the log's), "kiss-icp" (scan-to-map), "fused" (kiss-icp seeded by
                                        # wheel), "none" (no odometry: every scan an update, each particle moving at
                                        # its own recent velocity)
    cvSigmaXY: float = 0.02             # odometry "none": error of the constant-velocity prediction per update (m)
    cvSigmaTheta: float = 0.02          # ... and (rad), added to the srr/srt/str/stt terms of the prediction
    cvSmooth: int = 5                   # odometry "none": the velocity is the mean over this many updates
    cvSmoothTurn: int = 5               # ... and the turn rate over this many
    kissVoxel: float | None = None      # kiss-icp voxel (m); from the laser's range when not set
    kissThreads: int = 1                # kiss-icp registration threads (1: leave the cores to numba)
    # ROS bags (ignored for CARMEN logs)
    scanTopic: str = ""                 # LaserScan topic; "" = the bag's only one
    odomTopic: str = ""                 # Odometry topic; "" = the bag's only one, else /tf odom -> baseFrame
    baseFrame: str = ""                 # robot frame; "" = the Odometry child frame, else base_footprint/base_link
    laserPose: str = ""                 # "x,y,theta" of the laser in baseFrame when /tf_static lacks it

    def __post_init__(self):
        checks = [
            ("particles", self.particles >= 1, "must be at least 1"),
            ("delta", self.delta > 0, "must be a positive cell size in metres"),
            ("kernelSize", self.kernelSize >= 0, "must be >= 0"),
            ("iterations", self.iterations >= 0, "must be >= 0"),
            ("lsigma", self.lsigma > 0, "must be > 0"),
            ("sigma", self.sigma > 0, "must be > 0"),
            ("ogain", self.ogain > 0, "must be > 0"),
            ("lskip", self.lskip >= 0, "must be >= 0"),
            ("coarseSkip", self.coarseSkip >= 0, "must be >= 0"),
            ("fitIterations", self.fitIterations >= 0, "must be >= 0"),
            ("fitFrom", self.fitFrom >= 0, "must be >= 0"),
            ("resampleThreshold", 0 <= self.resampleThreshold <= 1, "must be in [0, 1]"),
            ("lMin", self.lMin < self.lMax, "must be below lMax"),
            ("particleRays", self.particleRays >= 0, "must be >= 0 (inf: whole rays)"),
            ("mapModel", self.mapModel in ("logodds", "counting"), "must be 'logodds' or 'counting'"),
            ("matchGate", self.matchGate >= 0, "must be >= 0 (0: off)"),
            ("motionModel", self.motionModel in ("local", "pr"), "must be 'local' or 'pr'"),
            ("odomSource", self.odomSource in ("auto", "odom", "line"), "must be 'auto', 'odom' or 'line'"),
            ("odomJump", self.odomJump >= 0, "must be >= 0 metres (0 turns the check off)"),
            ("tileShift", 2 <= self.tileShift <= 8, "must be in 2..8"),
            ("odometry", self.odometry in SOURCES, "must be " + ", ".join(f"'{x}'" for x in SOURCES)),
            ("cvSigmaXY", self.cvSigmaXY > 0, "must be > 0 metres"),
            ("cvSigmaTheta", self.cvSigmaTheta > 0, "must be > 0 radians"),
            ("cvSmooth", self.cvSmooth >= 1, "must be at least 1 update"),
            ("cvSmoothTurn", self.cvSmoothTurn >= 1, "must be at least 1 update"),
            ("kissThreads", self.kissThreads >= 0, "must be >= 0 (0: all cores)"),
            ("llsamplestep", self.llsamplestep > 0, "must be > 0"),
            ("lasamplestep", self.lasamplestep > 0, "must be > 0"),
            ("fullnessThreshold", 0 < self.fullnessThreshold < 1, "must be in (0, 1)"),
        ]
        if self.laserPose:
            try:
                ok = len(self.laser_pose()) == 3
            except ValueError:
                ok = False
            checks.append(("laserPose", ok, "must be 'x,y,theta' (metres, metres, radians)"))
        if self.odomLag is not None:
            checks.append(("odomLag", math.isfinite(self.odomLag) and abs(self.odomLag) <= 5.0,
                           "must be a number of seconds within -5..5"))
        for name in ("maxRange", "maxUrange", "kissVoxel"):
            v = getattr(self, name)
            checks.append((name, v is None or (math.isfinite(v) and v > 0), "must be a positive number of metres"))
        for name, ok, what in checks:
            if not ok:
                raise ConfigError(f"config: {name} = {getattr(self, name)!r} {what}")

    # ---- construction ----------------------------------------------------------------------------
    @classmethod
    def field_names(cls):
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, d: dict, source: str = "config") -> "Config":
        known = {f.name: f for f in fields(cls)}
        out = {}
        for k, v in d.items():
            if k not in known:
                near = difflib.get_close_matches(k, known, n=1, cutoff=0.0)
                hint = f"; did you mean '{near[0]}'?" if near else ""
                raise ConfigError(f"{source}: unknown key '{k}'{hint}")
            out[k] = _coerce(known[k], v, source)
        return cls(**out)

    @classmethod
    def load(cls, path) -> "Config":
        try:
            with open(path, "rb") as f:
                d = _toml.load(f)
        except OSError as e:
            raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
        except _toml.TOMLDecodeError as e:
            raise ConfigError(f"{path}: not valid TOML: {e}") from None
        flat = {}
        for k, v in d.items():  # allow [sections] for grouping
            if isinstance(v, dict):
                flat.update(v)
            else:
                flat[k] = v
        return cls.from_dict(flat, str(path))

    def laser_pose(self):
        """laserPose as (x, y, theta), or None when not set."""
        if not self.laserPose:
            return None
        vals = [float(v) for v in self.laserPose.replace(" ", "").split(",")]
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise ValueError(self.laserPose)
        return tuple(vals)

    def source_options(self) -> dict:
        """The log reader's options: odometry source (CARMEN), topics and frames (bags)."""
        return {"odom_source": self.odomSource, "reverse_fix": self.odomReverseFix, "scan_topic": self.scanTopic,
                "odom_topic": self.odomTopic,
                "base_frame": self.baseFrame, "laser_pose": self.laser_pose(),
                "needs_odometry": self.odometry in ("wheel", "fused")}

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    def to_toml(self) -> str:
        lines = ["# rbpf effective configuration (GMapping parameter names)"]
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                lines.append(f"# {f.name} = (from the log)")
            elif isinstance(v, bool):
                lines.append(f"{f.name} = {'true' if v else 'false'}")
            elif isinstance(v, (int, float)) and not isinstance(v, bool):
                lines.append(f"{f.name} = {v!r}")
            else:
                lines.append(f'{f.name} = "{v}"')
        return "\n".join(lines) + "\n"


def _coerce(f, v, source):
    t = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    try:
        if t.startswith("bool"):
            if isinstance(v, bool):
                return v
            if isinstance(v, str) and v.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
                return v.lower() in ("true", "1", "yes", "on")
            raise ValueError
        if t.startswith("int"):
            if isinstance(v, float) and not v.is_integer():
                raise ValueError
            return int(v)
        if t.startswith("float"):
            if v is None or (isinstance(v, str) and v.lower() in ("none", "auto", "")):
                if "None" in t:
                    return None
                raise ValueError
            return float(v)
        return str(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: {f.name} = {v!r} is not a valid {t.split(' ')[0]}") from None

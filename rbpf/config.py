"""The run configuration: one frozen dataclass, GMapping's parameter names and defaults.

Its fields are the table ``rbpf/parameters.toml`` (each key's type, default, group in ``rbpf run --help``
and one-line meaning with its unit, kept as the field's metadata). Read from TOML (``--config``), every field
also a CLI option of the same name (``--linearUpdate 0.5``).
An unknown key is an error naming the key and the nearest known one. The effective config (with maxRange
and maxUrange filled in from the log) is written beside the results as ``config.toml``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
from dataclasses import dataclass, field, fields

from rbpf.errors import ConfigError

try:  # Python 3.11+
    import tomllib as _toml
except ModuleNotFoundError:  # pragma: no cover - 3.10
    import tomli as _toml


# the motion inputs: the log's wheel odometry, kiss-icp's registration, kiss-icp seeded by the wheels, none
ODOMETRY_SOURCES = ("wheel", "kiss-icp", "fused", "none")
# the final map: the inverse sensor model's log-odds, or the MAP map of a forward (beam) model (rbpf.forward)
MAP_MODELS = ("inverse", "forward")
# loop closure: while filtering and on the best path before the final map, only before the final map, never
LOOP_CLOSURES = ("online", "end", "off")

PARAMETERS = "parameters.toml"


def _parameters() -> dict:
    """The table of parameters: {group: {name: {default?, type, help, ...}}}, in file order."""
    with open(os.path.join(os.path.dirname(__file__), PARAMETERS), "rb") as f:
        return _toml.load(f)


TABLE = _parameters()
# the groups of rbpf run --help, in its order
GROUPS = tuple(TABLE)


def _with_parameters(cls):
    """``cls`` as a frozen dataclass whose fields are the table's parameters, in its order."""
    notes = cls.__dict__.get("__annotations__", {})
    cls.__annotations__ = notes
    for group, params in TABLE.items():
        for name, spec in params.items():
            meta = {"group": group, **{k: (tuple(v) if isinstance(v, list) else v) for k, v in spec.items()
                                       if k not in ("default", "type")}}
            notes[name] = spec["type"]
            setattr(cls, name, field(default=spec.get("default"), metadata=meta))
    return dataclass(frozen=True)(cls)


@_with_parameters
class Config:
    # ---- fixed choices: named here, not keys. Each was a switch or a tuning that the measurements across the
    # logs and the simulator's worlds left at one value (docs/design.md says why, one paragraph each) ----------
    motionModel = "local"        # the robot-frame Gaussian odometry model; 'pr' (rot1, trans, rot2) was no better
    proposalRematch = False      # the proposal reuses the climb's nearest hits (GMapping's rematch: 7x slower)
    odomSource = "line"          # CARMEN: the laser lines' odometry, as GMapping reads it
    odomReverseFix = True        # CARMEN: odometry advancing while ODOM's velocity is negative is mirrored
    cvSigmaXY = 0.02             # odometry 'none': error of the constant-velocity prediction per update (m)
    cvSigmaTheta = 0.05          # ... and of its angle (rad): a turn rate changing by 0.25 rad/s within 0.2 s
    cvSmooth = 5                 # ... the velocity and turn rate: the mean over this many updates
    cvSmoothTurn = 5
    tileShift = 5                # tiles of 32 x 32 cells
    fitFrom = 2                  # many particles: the fit takes over after this many of the climb's halvings
    kissThreads = 1              # kiss-icp on one thread (the filter's kernels take the cores)
    kissVoxel = None             # kiss-icp's voxel: from the laser's range
    lPrior = 0.0                 # log-odds of a cell never seen
    lMin, lMax = -2.0, 3.5       # log-odds clamped to these
    noHitStop = True             # a no-return ray clears nothing past the first occupied cell
    odomJump = 2.0               # odometry steps longer than this between scans are cut out (m)
    fullnessThreshold = 0.1      # a cell with hits / visits above this is occupied for matching
    matchGate = 8.0              # a match farther than this many motion-model sigmas from the odometry fails
                                 # (with odometry: without it the prediction is the filter's own, no evidence)

    # many particles (at least MANY_PARTICLES): cheaper matching and smaller particle maps, chosen by the count
    MANY_PARTICLES = 100

    @property
    def many_particles(self) -> bool:
        return self.particles >= self.MANY_PARTICLES

    @property
    def fitIterations(self) -> int:
        """> 0: the climb's last rounds replaced by at most this many least-squares passes."""
        return 10 if self.many_particles else 0

    @property
    def coarseSkip(self) -> int:
        """While the score is smoothed, the climb uses one beam in coarseSkip + 1."""
        return 3 if self.many_particles else 0

    @property
    def particleRays(self) -> float:
        """The particles' maps trace whole rays (inf) or each hit's last metres."""
        return 1.5 if self.many_particles else math.inf

    @property
    def llsamplestep(self) -> float:
        """The proposal's grid is the mode and one step either side in x and y."""
        return self.llsamplerange

    @property
    def lasamplestep(self) -> float:
        return self.lasamplerange

    def matching(self) -> dict:
        """The choices made from the particle count, for metrics.json."""
        return {"many_particles": self.many_particles, "threshold": self.MANY_PARTICLES,
                "fitIterations": self.fitIterations, "coarseSkip": self.coarseSkip,
                "particleRays": self.particleRays}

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
            ("resampleThreshold", 0 <= self.resampleThreshold <= 1, "must be in [0, 1]"),
            ("odometry", self.odometry in ODOMETRY_SOURCES, "must be " + ", ".join(f"'{x}'" for x in ODOMETRY_SOURCES)),
            ("mapModel", self.mapModel in MAP_MODELS, "must be " + ", ".join(f"'{x}'" for x in MAP_MODELS)),
            ("loopClosure", self.loopClosure in LOOP_CLOSURES,
             "must be " + ", ".join(f"'{x}'" for x in LOOP_CLOSURES)),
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
        for name in ("maxRange", "maxUrange"):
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
            if k not in known and hasattr(cls, k):
                fixed = getattr(cls, k)
                why = (f"chosen from the number of particles (at least {cls.MANY_PARTICLES}: many-particle matching)"
                       if isinstance(fixed, property) else f"fixed at {fixed!r}")
                raise ConfigError(f"{source}: '{k}' is not a key: {why} (docs/design.md)")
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
                "needs_odometry": self.uses_wheels}

    @property
    def closes_loops(self) -> bool:
        """Whether loops are closed on the best path before the final map."""
        return self.loopClosure != "off"

    @property
    def closes_loops_online(self) -> bool:
        """Whether loops are closed while filtering too."""
        return self.loopClosure == "online"

    @property
    def uses_wheels(self) -> bool:
        """Whether the filter's motion input is the log's wheel odometry (alone or seeding kiss-icp)."""
        return self.odometry in ("wheel", "fused")

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    def to_toml(self) -> str:
        lines = ["# rbpf effective configuration (GMapping parameter names)",
                 f"# many-particle matching: {'on' if self.many_particles else 'off'} (particles >= "
                 f"{self.MANY_PARTICLES}; fitIterations {self.fitIterations}, coarseSkip {self.coarseSkip}, "
                 f"particleRays {self.particleRays})"]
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
        pair = f.metadata.get("from_bool")
        if pair and (isinstance(v, bool) or str(v).lower() in ("true", "false")):
            return pair[0] if str(v).lower() == "true" else pair[1]
        return str(v)
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: {f.name} = {v!r} is not a valid {t.split(' ')[0]}") from None

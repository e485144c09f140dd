"""Per-service status models, published once per second on ``bioimp/{robot}/status/{service}``."""

from __future__ import annotations

from typing import Final, Literal, get_args

from pydantic import Field

from schemas.messages import JointGains, Message, Model, NonNegative

Lifecycle = Literal["inactive", "active", "faulted"]
"""The controller's lifecycle (docs/controller.md "Lifecycle")."""
ControllerClock = Literal["state", "internal"]
"""What paces the controller's ticks: each JointState received, or its own deadline timer."""
CONTROLLER_CLOCKS: Final[tuple[ControllerClock, ...]] = get_args(ControllerClock)
SimClock = Literal["lockstep", "realtime"]
"""What paces the simulator: each answered state (lockstep), or the wall clock."""
SIM_CLOCKS: Final[tuple[SimClock, ...]] = get_args(SimClock)
RobotClock = Literal[SimClock, "robot"]
"""A robot side's clock: the simulator's, or the arm's own (the gateway)."""

LATE_TICK_US = 100
"""Internal clock: a tick that starts later than this after its deadline counts as late."""
LATENCY_BUCKET_US = 25
"""Width of a bucket of RobotStatus.command_latency_histogram."""
LATENCY_BUCKETS = 200
"""Buckets of 25 us up to 5 ms, then one for everything slower."""

RobotMode = Literal["torque", "safe", "estop"]
"""A robot side's mode. torque: applying commands; safe: watchdog hold; estop: latched stop."""
RobotBackend = Literal["sim", "gateway", "ros2"]
"""Which robot side: the simulator, the Baxter gateway or the ROS 2 gateway."""


class Summary(Model):
    """Distribution of a timing figure over the last status period, microseconds."""

    count: int = Field(default=0, ge=0)
    p50_us: NonNegative = 0.0
    p99_us: NonNegative = 0.0
    max_us: NonNegative = 0.0


class ControllerStatus(Message):
    lifecycle: Lifecycle
    lifecycle_reason: str = Field(default="", max_length=200, description="Why it is in it.")
    estop_engaged: bool
    clock: ControllerClock
    period_s: float = Field(
        default=0.001, gt=0.0, description="Nominal control period 1 / --rate-hz, s."
    )
    scheduler: str = Field(max_length=200, description="What real-time setup the process got.")
    ticks: int = Field(
        ge=0, description="Ticks since start: states handled (state clock) or timer ticks."
    )
    commands: int = Field(ge=0, description="JointCommands published since start.")
    tick_rate_hz: NonNegative = Field(description="Ticks per second over the last period.")
    compute: Summary = Field(description="Per tick: state checks, law.step and saturation.")
    latency: Summary = Field(description="State stamp_ns to command publish, across processes.")
    jitter: Summary = Field(description="Internal clock: |actual - planned| tick start.")
    deadline_misses: int = Field(
        ge=0, description="Internal clock: deadlines skipped; state clock: ticks over one period."
    )
    late_ticks: int = Field(
        default=0,
        ge=0,
        description="Internal clock: ticks started more than LATE_TICK_US (100 us) after "
        "their deadline, since start.",
    )
    states_skipped: int = Field(
        default=0, ge=0, description="States replaced in the hand-off before the loop took them."
    )
    rejected: dict[str, int] = Field(description="Rejected inputs by reason since start.")
    gains_revision: int = Field(ge=0)
    limits_revision: int = Field(ge=0)
    last_state_seq: int | None = Field(default=None, ge=0)
    gains_target: JointGains | None = Field(
        default=None, description="The per-joint gains of the revision in force (the target)."
    )
    gains_applied: JointGains | None = Field(
        default=None, description="The per-joint gains the law uses now, on their way there."
    )
    gains_settling: bool = Field(
        default=False, description="The applied gains are still moving to the target."
    )
    tank_level_j: NonNegative | None = Field(
        default=None, description="Energy tank level, J (null: no tank in the gains)."
    )
    tank_depleted: bool = Field(
        default=False, description="The tank is at its floor: K may not rise, u may not inject."
    )
    tank_depletions: int = Field(
        default=0, ge=0, description="Times the tank reached its floor since start."
    )


class RobotStatus(Message):
    backend: RobotBackend
    clock: RobotClock
    mode: RobotMode = Field(
        description="torque: applying commands; safe: watchdog hold; estop: latched stop."
    )
    scenario: str = Field(default="none", max_length=32)
    gravity_compensation: bool
    steps: int = Field(ge=0, description="Physics steps (sim) or states published (gateway).")
    sim_time: NonNegative | None = None
    real_time_factor: NonNegative | None = None
    lateness: Summary = Field(description="Realtime: step start after its deadline.")
    deadline_misses: int = Field(
        default=0, ge=0, description="Realtime: 1 ms deadlines skipped because a step ran late."
    )
    missed_commands: int = Field(
        ge=0, description="Steps taken without a fresh command (lockstep: waits that timed out)."
    )
    watchdog_trips: int = Field(ge=0, description="Entries into safe mode by the watchdog.")
    answered_pct: float | None = Field(
        default=None,
        ge=0,
        le=100,
        description="Steps of the last period that applied a fresh command, % (None: no step).",
    )
    command_latency: Summary = Field(
        default_factory=Summary,
        description="State published -> the command answering it received, on this side's "
        "clock, over the last period (both transport legs and the controller).",
    )
    command_latency_histogram: list[int] = Field(
        default_factory=list,
        max_length=LATENCY_BUCKETS + 1,
        description="command_latency since start, counted in 25 us buckets (the last: >= 5 "
        "ms), so a benchmark gets whole-run percentiles from two statuses.",
    )
    limit_ticks: dict[str, int] = Field(
        default_factory=dict,
        description="Steps (sim) or commands (gateway) on which a limit rule acted, by kind.",
    )
    rejected: dict[str, int] = Field(description="Rejected commands/inputs by reason since start.")
    limits_revision: int = Field(ge=0)
    estop_engaged: bool
    robot_enabled: bool | None = Field(default=None, description="Gateway: Baxter motors enabled.")
    ros_connected: bool | None = Field(default=None, description="Gateway: ROS master reachable.")
    commands_forwarded: int | None = Field(
        default=None, ge=0, description="Gateway: JointCommands sent on to the robot."
    )


class SupervisorStatus(Message):
    url: str = Field(max_length=200)
    requests: int = Field(ge=0)
    gains_revision: int | None = Field(default=None, description="Last accepted gains revision.")
    limits_revision: int | None = Field(default=None, description="Last accepted limits revision.")
    estop_engaged: bool = Field(default=False, description="The supervisor's own e-stop latch.")
    stream_clients: int = Field(default=0, ge=0, description="Open telemetry WebSockets.")
    audit_entries: int = Field(default=0, ge=0)
    rejected: dict[str, int] = Field(
        default_factory=dict, description="Rejected bus inputs by reason since start."
    )


class RecorderStatus(Message):
    path: str = Field(max_length=1000, description="The MCAP file being written.")
    messages: int = Field(ge=0, description="Messages written since start.")
    dropped: int = Field(ge=0, description="queue_overflows + seq_gaps: messages known lost.")
    channels: int = Field(ge=0, description="Channels (concrete keys) seen so far.")
    bytes_written: int = Field(ge=0, description="File size on disk, bytes.")
    queue_overflows: int = Field(
        default=0, ge=0, description="Samples refused because the writer queue was full."
    )
    seq_gaps: int = Field(
        default=0, ge=0, description="Messages missing from a key's seq sequence (lost upstream)."
    )
    publisher_restarts: int = Field(
        default=0, ge=0, description="Times a key's seq went backwards (its publisher restarted)."
    )
    queue_depth: int = Field(default=0, ge=0, description="Samples waiting for the writer now.")
    last_seq: dict[str, int] = Field(
        default_factory=dict, description="Last seq written per key (keys carrying a seq)."
    )

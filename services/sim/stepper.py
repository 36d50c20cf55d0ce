"""One simulated robot: world + sensors + expert pilot, as the messages a real robot would send.

Shared by the live sim service and the lockstep runner, so both produce the
same messages from the same seed and commands. It knows nothing of Zenoh or
MCAP: `observe()` returns wire messages, `advance()` applies a command.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from schemas.messages import Detections, Header, Odometry, SimTruth, TargetSelection, Twist
from services.sim.expert import ExpertPilot, PilotAction, PilotConfig
from services.sim.sensors import SensorConfig, SensorSuite
from services.sim.state import Task, to_robot_frame, to_truth
from services.sim.world import World, WorldConfig

#: Components that draw random numbers, each from its own stream.
_STREAMS = {"world": 0, "sensors": 1, "pilot": 2}


def stream_seed(seed: int, episode: int, component: str) -> int:
    """An independent 63-bit seed per (run seed, episode, component).

    Separate streams keep, e.g., a change in the sensor model from shifting the
    people's trajectories of the same seed.
    """
    sequence = np.random.SeedSequence([seed, episode, _STREAMS[component]])
    return int(sequence.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


@dataclass(frozen=True)
class SimConfig:
    world: WorldConfig = field(default_factory=WorldConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    pilot: PilotConfig = field(default_factory=PilotConfig)


def pilot_for_base(config: SimConfig) -> PilotConfig:
    """The pilot's config with the base's own limits and control period.

    The world's RobotLimits is the one source of truth: a pilot that believed
    in other limits would demonstrate commands the base cannot execute.
    """
    limits, world = config.world.robot, config.world
    return replace(
        config.pilot,
        v_min=limits.v_min,
        v_max=limits.v_max,
        omega_max=limits.omega_max,
        accel=limits.accel,
        decel=limits.decel,
        angular_accel=limits.alpha,
        dt=world.dt,
    )


@dataclass(frozen=True)
class Observation:
    """Everything the simulated robot emits at one tick, stamped alike."""

    laser: Detections
    rgbd: Detections
    odom: Odometry
    truth: SimTruth


class SimStepper:
    """World, sensors and pilot for one task; episodes numbered from 0."""

    def __init__(
        self, task: Task, config: SimConfig | None = None, seed: int = 0, first_episode: int = 0
    ) -> None:
        """`first_episode`: start at that episode of `seed`, as if the earlier ones had run
        (an episode depends only on (seed, episode), so trials can run any one alone)."""
        if first_episode < 0:
            raise ValueError(f"first_episode must be >= 0, got {first_episode}")
        self.task = task
        self.config = config or SimConfig()
        self.seed = seed
        self.episode = first_episode - 1
        self.clock_offset = 0.0
        self.world = World(task, self.config.world, seed=stream_seed(seed, 0, "world"))
        self.sensors = SensorSuite(self.config.sensors, seed=stream_seed(seed, 0, "sensors"))
        self.pilot = ExpertPilot(
            task, pilot_for_base(self.config), seed=stream_seed(seed, 0, "pilot")
        )
        self.last_action: PilotAction | None = None
        self._started = False  # the first episode starts the clock at 0
        self._target_sent: int | None = None
        self._chosen_at: float | None = None  # stamp of the pilot's standing choice
        self.new_episode()

    @property
    def now(self) -> float:
        """Sim time of the current state: continuous across episodes."""
        return self.clock_offset + self.world.seconds

    def new_episode(self) -> None:
        """Start the next episode; the clock keeps running."""
        if self._started:
            self.clock_offset = self.now + self.world.config.dt
        self._started = True
        self.episode += 1
        state = self.world.reset(
            seed=stream_seed(self.seed, self.episode, "world"), episode=self.episode
        )
        self.sensors.reseed(stream_seed(self.seed, self.episode, "sensors"))
        self.sensors.reset(state)
        self.pilot.reset(state, seed=stream_seed(self.seed, self.episode, "pilot"))
        self.last_action = None
        self._target_sent = None
        self._chosen_at = None

    @property
    def done(self) -> bool:
        return self.world.done

    def observe(self) -> Observation:
        """Sense the current state: detections, odometry and truth, stamped now."""
        state = self.world.state
        stamp = self.now
        laser, rgbd = self.sensors.detect(state)
        ox, oy, otheta, ov, oomega = self.sensors.odometry(state, self.world.config.dt)
        action = self.last_action
        truth = to_truth(
            state,
            Header(stamp=stamp, frame="world"),
            goal=None if action is None else action.goal,
            wizard_action="" if action is None else action.wizard_action,
        )
        return Observation(
            laser=Detections(header=Header(stamp=stamp), sensor="laser", detections=laser),
            rgbd=Detections(header=Header(stamp=stamp), sensor="rgbd", detections=rgbd),
            odom=Odometry(
                header=Header(stamp=stamp, frame="odom"),
                x=ox,
                y=oy,
                theta=otheta,
                v=ov,
                omega=oomega,
            ),
            truth=truth,
        )

    def pilot_act(self) -> tuple[Twist, TargetSelection]:
        """The expert's command on the current state, and its target choice.

        The target goes out as a point in the robot frame, as a pilot clicking
        on the person in the camera image would give it; never as a truth id,
        which means nothing to a tracker. It goes out every tick: a new choice
        when the pilot changes its mind, else a refresh of the standing one
        (same `chosen_at`) with where that person is now, so that a perception
        joining late learns the target, not where it stood when chosen.
        """
        state = self.world.state
        action = self.pilot.act(state)
        self.last_action = action
        stamp = self.now
        twist = Twist(header=Header(stamp=stamp), v=action.v, omega=action.omega, source="pilot")
        if action.target_id != self._target_sent or self._chosen_at is None:
            self._target_sent = action.target_id
            self._chosen_at = stamp
        person = None if action.target_id is None else state.person(action.target_id)
        if person is None:
            selection = TargetSelection(header=Header(stamp=stamp), chosen_at=self._chosen_at)
        else:
            x, y = to_robot_frame(state.robot, person.x, person.y)
            selection = TargetSelection(
                header=Header(stamp=stamp), x=x, y=y, chosen_at=self._chosen_at
            )
        return twist, selection

    def advance(self, v: float, omega: float) -> None:
        """Apply the base command for one step."""
        self.world.step(v, omega)

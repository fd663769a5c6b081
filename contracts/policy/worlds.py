"""Which worlds the simulated robots drive in: the env's configuration and deterministic episode seeds."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

from sim.env import SimConfig
from sim.envspec import EVAL_SEED_OFFSET, Ranges, Split
from sim.gaps import Gaps

#: The shifted distribution the fleet drives in (unseen layouts, noisy actuation and tracking): what a
#: deployed policy meets, and the learner's training distribution does not have. The fleet's robots
#: share a build flaw, as real ones do: a weak left motor (80% gain) and 150 ms of actuation delay;
#: on the learner's 100 held-out worlds they take the shipped policy from 0.80 success (an ideal robot)
#: to 0.73, and the learner's wheel calibration back to 0.79 (docs/learner.md).
FIELD_GAPS = Gaps(wheel_gain=(0.8, 1.0), wheel_gain_spread=0.1, dead_band=0.04, delay_s=0.15, pose_noise=(0.01, 0.01),
                  pose_drift=(0.01, 0.005), tracking_loss_rate=0.02, tracking_loss_s=(0.5, 2.0),
                  sonar_noise=0.02, gyro_noise=0.01, accel_noise=0.05, encoder_noise=0.5,
                  depth_ray_noise=0.01, boundary_noise=1.0)


@dataclass(frozen=True)
class WorldPlan:
    split: Split = "eval"
    gaps: Gaps = FIELD_GAPS
    ranges: Ranges = field(default_factory=Ranges)

    def config(self) -> SimConfig:
        # The floor boundary is the policy's features. The app decides the stops, so the env's own
        # episode end (goal radius, max steps) is not used. One world per episode (reset with the
        # episode's seed): ~3 ms, against hundreds of steps, and each episode is reproducible alone.
        return SimConfig(ranges=self.ranges, split=self.split, observations=("goal", "boundary"), gaps=self.gaps,
                         ticks_per_rev=40, max_steps=1 << 30)


def episode_seed(seed: int, robot_index: int, episode: int) -> int:
    """The RNG seed of one episode, from (process seed, robot index, episode number) alone."""
    digest = hashlib.blake2b(f"{seed}/{robot_index}/{episode}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") % EVAL_SEED_OFFSET

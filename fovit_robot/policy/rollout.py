"""Running a GazePolicy in environments: replanning, temporal ensembling and fov-act's gaze.

The network (:class:`~fovit_robot.policy.GazePolicy`: encode, sample a chunk) keeps no episode
state; :class:`PolicyRollout` does, for B environments stepped together (the split LeRobot makes
between ACT's model and its policy's action queue / temporal ensembler). Tensors in, tensors out:

```
rollout = PolicyRollout(GazePolicy.load("runs/fov_act").eval())
rollout.reset(seed=0)                          # per episode (seeds the flow noise)
action = rollout.select_action(batch)          # {image_key: (B,3,H,W), state_key: (B,S)} -> (B,A)
```

``fovit_robot.eval`` runs it with B = 1 per environment process; the LeRobot policy type
(``fovit_robot.lerobot``) runs it over LeRobot's batch of environments.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from fovit_robot.policy.ensemble import TemporalEnsembler

__all__ = ["PolicyRollout"]


class PolicyRollout:
    """Episode state of a policy over B environments that reset and step together.

    Every ``config.replan_every`` steps (or when no plan covers the step) a new chunk is sampled
    for the whole batch; the action of each step is the temporal ensemble of the live plans
    (``config.temporal_ensemble``, ACT's exp(-k i) weights) or the newest plan's. fov-act foveates
    at the gaze its newest plan predicted for the current step (the image centre before the
    first plan).

    Args:
        policy: a GazePolicy (any module with its ``config`` and ``sample_chunk``), in eval mode
            when actions are selected.

    Attributes:
        last_gaze: (B, 2) foveation centre of the latest plan, or None (uniform variants, or no
            plan yet).
        step: steps taken since :meth:`reset`.
    """

    def __init__(self, policy: torch.nn.Module) -> None:
        self.policy = policy
        config = policy.config
        self.ensembler = TemporalEnsembler(
            config.chunk_size, config.ensemble_decay, config.temporal_ensemble
        )
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start new episodes: forget the plans, the step counter and fov-act's gaze.

        Args:
            seed: seeds the flow noise of these episodes' plans (reproducible rollouts); None uses
                torch's global generator.
        """
        self.generator: torch.Generator | None = None
        if seed is not None:
            device = next(self.policy.parameters()).device
            self.generator = torch.Generator(device=device).manual_seed(int(seed))
        self.ensembler.reset()
        self.step = 0
        self.last_gaze: torch.Tensor | None = None

    @torch.no_grad()
    def select_action(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """One step of every environment.

        Args:
            batch: the current observations, ``{config.image_key: (B, 3, H, W), config.state_key:
                (B, S)}`` on the policy's device (see
                :func:`fovit_robot.policy.observation_to_batch` for one env observation).

        Returns:
            (B, A) actions, A = ``config.action_dim``, on the policy's device.

        Raises:
            RuntimeError: the policy is in training mode.
            ValueError: B changed within an episode.
        """
        if self.policy.training:
            raise RuntimeError("PolicyRollout.select_action: call policy.eval() first")
        config = self.policy.config
        if self.step % config.replan_every == 0 or not self.ensembler.covers(self.step):
            gaze = self._planned_gaze(batch) if config.gaze_source == "policy" else None
            chunk, self.last_gaze = self.policy.sample_chunk(
                batch, gaze=gaze, generator=self.generator
            )
            latest = self.ensembler.latest()
            if latest is not None and latest[1].shape[0] != chunk.shape[0]:
                raise ValueError(
                    f"PolicyRollout: the batch has {chunk.shape[0]} environments, the episode "
                    f"started with {latest[1].shape[0]}; call reset() between episodes"
                )
            self.ensembler.add(self.step, chunk)
        action = self.ensembler.action(self.step)
        self.step += 1
        return action[..., : config.action_dim]

    def _planned_gaze(self, batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """fov-act: (B, 2) gaze of the newest plan for this step; the image centre before any."""
        config = self.policy.config
        latest = self.ensembler.latest()
        if latest is None:
            images = batch[config.image_key]
            return torch.zeros(images.shape[0], 2, device=images.device)
        start, chunk = latest
        index = min(self.step - start, config.chunk_size - 1)
        return chunk[:, index, config.action_dim :]

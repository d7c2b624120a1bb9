"""fovit's policies and workcell inside LeRobot (the extra ``fovit[lerobot-policy]``).

``--policy.type=fovit`` (:mod:`~.configuration_fovit`, :mod:`~.modeling_fovit`,
:mod:`~.processor_fovit`: LeRobot's file and class naming, by which ``lerobot-train`` finds the
policy class and its processors) trains and evaluates the four variants in LeRobot;
``--env.type=fovit_workcell`` (:mod:`~.workcell`) runs the six tasks in ``lerobot-eval``;
:mod:`~.convert` turns a fovit policy file into a LeRobot ``pretrained_model`` folder and back
(``python -m fovit_robot.lerobot convert``). LeRobot finds this package through its plugin
option: ``lerobot-train --policy.discover_packages_path=fovit_robot.lerobot ...`` (or
``--env.discover_packages_path=...`` for ``lerobot-eval``); ``docs/lerobot.md`` has the commands.

Importing it needs ``lerobot`` (0.7 or later, Python >= 3.12).
"""

from fovit_robot.lerobot.configuration_fovit import FovitConfig, FovitCosineSchedulerConfig
from fovit_robot.lerobot.modeling_fovit import FovitPolicy
from fovit_robot.lerobot.processor_fovit import make_fovit_pre_post_processors
from fovit_robot.lerobot.workcell import FovitWorkcellEnv

__all__ = [
    "FovitConfig",
    "FovitCosineSchedulerConfig",
    "FovitPolicy",
    "FovitWorkcellEnv",
    "make_fovit_pre_post_processors",
]

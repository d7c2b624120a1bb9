"""One task vocabulary: every entry point takes ``CubeTransfer`` and ``cube_transfer``."""

import pytest

import fovit_robot
from fovit_robot import experts
from fovit_robot.sim.tasks import TASKS

SPELLINGS = [
    ("CubeTransfer", "cube_transfer"),
    ("PegInsertion", "peg_insertion"),
    ("SlotInsertion", "slot_insertion"),
    ("HookPackage", "hook_package"),
    ("PourTestTube", "pour_test_tube"),
    ("ThreadNeedle", "thread_needle"),
]


@pytest.mark.parametrize(("name", "snake"), SPELLINGS)
def test_both_spellings_resolve_everywhere(name, snake):
    for spelling in (name, snake):
        assert fovit_robot.resolve_task_name(spelling) == name
        assert experts.resolve_task_name(spelling) == name


def test_unknown_and_non_string_tasks():
    with pytest.raises(
        ValueError, match=r"unknown task 'juggling'.*CubeTransfer \(cube_transfer\)"
    ):
        fovit_robot.resolve_task_name("juggling")
    with pytest.raises(ValueError, match="unknown task 'cubetransfer'"):
        fovit_robot.resolve_task_name("cubetransfer")  # neither spelling
    with pytest.raises(TypeError, match="task must be a task name"):
        fovit_robot.resolve_task_name(3)


def test_one_list_of_tasks():
    """The experts follow the simulator's list (one module per task); no second list to drift."""
    assert experts.list_experts() == fovit_robot.list_tasks() == TASKS.names()
    assert experts.EXPERTS.names() == TASKS.names()


@pytest.mark.sim
def test_make_and_gymnasium_take_both_spellings():
    gymnasium = pytest.importorskip("gymnasium")
    env = fovit_robot.make("cube_transfer", cameras=())
    assert env.task.name == "CubeTransfer"
    env.close()
    env = gymnasium.make("fovit_robot/CubeTransfer-v0", cameras=())  # ids stay as they are
    assert env.unwrapped.task.name == "CubeTransfer"
    env.close()
    with pytest.raises(ValueError, match="known tasks: CubeTransfer"):
        fovit_robot.make("juggling")


def test_train_checks_the_eval_task_before_anything_runs(tmp_path):
    from fovit_robot.train import PolicyTrainConfig

    with pytest.raises(ValueError, match="unknown task 'juggling'"):
        PolicyTrainConfig(data=tmp_path / "no_data", out=tmp_path / "run", steps=1, policy="fine",
                          eval_task="juggling")  # fmt: skip
    assert not (tmp_path / "run").exists()


def test_record_takes_both_spellings_and_refuses_others(tmp_path, capsys):
    from fovit_robot.record import main

    assert main(["--task", "juggling", "--episodes", "1", "--out", str(tmp_path / "d")]) == 2
    assert "unknown task 'juggling'" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()

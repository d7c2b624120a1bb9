"""fovit.registry.Registry: values, lazy factories, the decorator form, errors naming the keys."""

from __future__ import annotations

import pytest

from fovit.registry import Registry


def test_values_and_names_keep_registration_order() -> None:
    sizes: Registry[dict[str, int]] = Registry("ViT size")
    tiny = {"embed_dim": 192}
    assert sizes.register("vit_tiny", tiny) is tiny
    sizes.register("vit_base", {"embed_dim": 768})
    assert sizes.get("vit_tiny") is tiny
    assert sizes.names() == ["vit_tiny", "vit_base"] == list(sizes)
    assert "vit_base" in sizes and "vit_small" not in sizes and len(sizes) == 2
    assert sizes.register("none", None) is None and sizes.get("none") is None  # None is a value


def test_factory_is_built_once_on_first_get() -> None:
    calls: list[str] = []

    def build() -> list[int]:
        calls.append("built")
        return [1, 2, 3]

    registry: Registry[list[int]] = Registry("table")
    assert registry.register("squares", factory=build) is build
    assert calls == [] and "squares" in registry  # registering builds nothing
    first = registry.get("squares")
    assert registry.get("squares") is first and calls == ["built"]


def test_a_failing_factory_is_tried_again() -> None:
    attempts: list[int] = []

    def flaky() -> int:
        attempts.append(1)
        if len(attempts) == 1:
            raise RuntimeError("not yet")
        return 7

    registry: Registry[int] = Registry("number")
    registry.register("seven", factory=flaky)
    with pytest.raises(RuntimeError, match="not yet"):
        registry.get("seven")
    assert registry.get("seven") == 7 and len(attempts) == 2


def test_decorator_registers_the_object_and_returns_it_unchanged() -> None:
    experts: Registry[type] = Registry("expert")

    @experts.register("CubeTransfer")
    class CubeTransferExpert:
        pass

    assert experts.get("CubeTransfer") is CubeTransferExpert
    assert CubeTransferExpert.__name__ == "CubeTransferExpert"


def test_unknown_name_lists_the_known_ones() -> None:
    registry: Registry[int] = Registry("pattern")
    registry.register("foveated", 1)
    registry.register("fine", 2)
    with pytest.raises(ValueError, match="unknown pattern 'nope'; expected one of: foveated, fine"):
        registry.get("nope")
    with pytest.raises(ValueError, match="none registered"):
        Registry("task").get("CubeTransfer")
    with pytest.raises(TypeError, match="pattern name must be a string, got int"):
        registry.get(3)  # type: ignore[arg-type]


def test_taken_names_need_overwrite_which_drops_the_built_value() -> None:
    registry: Registry[str] = Registry("variant")
    registry.register("fov-act", factory=lambda: "old")
    assert registry.get("fov-act") == "old"
    with pytest.raises(ValueError, match="'fov-act' is already registered; pass overwrite=True"):
        registry.register("fov-act", "new")
    with pytest.raises(ValueError, match="already registered"):

        @registry.register("fov-act")
        def builder() -> None: ...

    registry.register("fov-act", factory=lambda: "newer", overwrite=True)
    assert registry.get("fov-act") == "newer"
    registry.register("fov-act", "newest", overwrite=True)
    assert registry.get("fov-act") == "newest" and registry.names() == ["fov-act"]


def test_unregister_removes_and_rejects_unknown_names() -> None:
    registry: Registry[int] = Registry("workload")
    registry.register("vit", 1)
    registry.register("train", factory=lambda: 2)
    registry.unregister("train")
    assert registry.names() == ["vit"]
    with pytest.raises(ValueError, match="unknown workload 'train'; expected one of: vit"):
        registry.unregister("train")
    registry.register("train", 3)  # free again, no overwrite needed
    assert registry.get("train") == 3


def test_value_type_and_prepare_check_values_and_factory_results() -> None:
    renamed: list[str] = []

    def stamp(name: str, value: dict) -> dict:
        renamed.append(name)
        return {**value, "name": name}

    registry: Registry[dict] = Registry("pattern", value_type=dict, prepare=stamp)
    assert registry.register("grid", {"side": 16}) == {"side": 16}  # returns what it was given
    assert registry.get("grid") == {"side": 16, "name": "grid"}
    with pytest.raises(TypeError, match="pattern 'bad' must be of type dict, got str"):
        registry.register("bad", "not a pattern")
    assert "bad" not in registry
    registry.register("lazy", factory=lambda: ["wrong type"])
    assert renamed == ["grid"]  # prepare runs for a factory only when it is built
    with pytest.raises(TypeError, match="pattern 'lazy' must be of type dict, got list"):
        registry.get("lazy")
    either = Registry("size", value_type=(int, float))
    with pytest.raises(TypeError, match="must be of type int or float, got str"):
        either.register("x", "1")


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda r: r.register("", 1), ValueError, "non-empty"),
        (lambda r: r.register(5, 1), TypeError, "must be a string, got int"),
        (lambda r: r.register("a", 1, factory=lambda: 1), TypeError, "not both"),
        (lambda r: r.register("a", factory=3), TypeError, "zero-argument callable, got int"),
        (lambda r: Registry(""), ValueError, "kind must be a non-empty string"),
    ],
)
def test_bad_registrations_are_rejected(call, error, message) -> None:
    with pytest.raises(error, match=message):
        call(Registry("thing"))


def test_repr_names_the_kind_and_keys() -> None:
    registry: Registry[int] = Registry("size")
    registry.register("s", 1)
    assert repr(registry) == "Registry('size', names=['s'])"


def _policy_variant(name: str):
    from fovit_robot.policy.config import PolicyConfig

    return PolicyConfig(variant=name)


def _size_preset(name: str):
    from fovit_robot.policy.config import make_config

    return make_config("fine", name)


def _task(name: str):
    from fovit_robot.sim.tasks import TASKS

    return TASKS.get(name)


def _expert(name: str):
    from fovit_robot.experts import EXPERTS

    return EXPERTS.get(name)


def _pattern(name: str):
    import fovit

    return fovit.get_pattern(name)


def _workload(name: str):
    from fovit.profile.workloads import get_workload

    return get_workload(name)


@pytest.mark.parametrize(
    "lookup, message",
    [
        (_pattern, "unknown pattern 'nope'; expected one of: foveated, fine, coarse, stt"),
        (_task, "unknown task 'nope'; expected one of: CubeTransfer, PegInsertion, SlotInsertion"),
        (_expert, "unknown scripted expert 'nope'; expected one of: CubeTransfer, PegInsertion"),
        (_policy_variant, "PolicyConfig: unknown policy variant 'nope'; expected one of: fine, "
                          "coarse, fov-unet, fov-act"),
        (_size_preset, "make_config: unknown size preset 'nope'; expected one of: paper, cpu"),
        (_workload, "unknown workload 'nope'; expected one of: foveate, "),
    ],
)  # fmt: skip
def test_every_registry_names_its_choices_for_an_unknown_name(lookup, message) -> None:
    with pytest.raises(ValueError) as caught:
        lookup("nope")
    assert str(caught.value).startswith(message)


def test_the_project_registries_are_registry_objects() -> None:
    import fovit.patterns
    from fovit.profile import workloads
    from fovit_robot.experts import EXPERTS
    from fovit_robot.policy.config import POLICY_VARIANTS, SIZE_PRESETS, PolicyVariant
    from fovit_robot.sim.tasks import TASKS

    for registry in (fovit.patterns.PATTERNS, workloads._WORKLOADS, EXPERTS, TASKS,
                     POLICY_VARIANTS, SIZE_PRESETS):  # fmt: skip
        assert isinstance(registry, Registry)
    assert EXPERTS.names() == TASKS.names()
    assert POLICY_VARIANTS.get("fov-act") == PolicyVariant("foveated", "policy")
    with pytest.raises(ValueError, match="gaze_source must be one of"):
        PolicyVariant("foveated", "eyes")


def test_a_registered_policy_variant_builds_a_config() -> None:
    from fovit_robot.policy.config import POLICY_VARIANTS, PolicyVariant, make_config

    POLICY_VARIANTS.register("stt-act", PolicyVariant("stt", "policy"))
    try:
        config = make_config("stt-act", "cpu")
        assert (config.pattern, config.gaze_source, config.output_dim) == ("stt", "policy", 23)
    finally:
        POLICY_VARIANTS.unregister("stt-act")

"""fovit.profile: FLOP counts vs closed forms and the paper, memory tracking, workloads, CLI."""

from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

import fovit
from fovit import profile as fp
from fovit.profile import builtin, timing, workloads
from fovit.registry import Registry


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread: on a CPU shared with other jobs, two OpenMP threads run tiny models many
    times slower (every parallel region waits for a descheduled thread)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


# -- FLOP counting on hand-built modules -----------------------------------------------------------


@pytest.mark.parametrize("device", ["cpu", "meta"])
def test_linear_counts_one_mac_per_weight_per_row(device: str) -> None:
    layer = torch.nn.Linear(32, 48).to(device)
    x = torch.randn(4, 10, 32, device=device)
    count = fp.count_flops(layer, x)
    assert count.macs == 4 * 10 * 32 * 48  # bias adds are not counted
    assert count.flops == 2 * count.macs


@pytest.mark.parametrize("device", ["cpu", "meta"])
@pytest.mark.parametrize("masked", [False, True])
def test_sdpa_counts_both_matmuls(device: str, masked: bool) -> None:
    batch, heads, queries, keys, dim = 2, 3, 5, 7, 8
    q = torch.randn(batch, heads, queries, dim, device=device)
    k = torch.randn(batch, heads, keys, dim, device=device)
    mask = torch.ones(batch, 1, 1, keys, dtype=torch.bool, device=device) if masked else None
    count = fp.count_flops(F.scaled_dot_product_attention, q, k, k, attn_mask=mask)
    assert count.flops == 2 * (2 * batch * heads * queries * keys * dim)


def test_sdpa_on_cpu_is_the_kernel_torch_has_no_formula_for() -> None:
    from torch.utils.flop_counter import FlopCounterMode

    q = torch.randn(1, 2, 4, 8)
    with FlopCounterMode(display=False) as plain:
        F.scaled_dot_product_attention(q, q, q)
    assert (
        plain.get_total_flops() == 0
    )  # why EXTRA_FLOP_FORMULAS exists; drop it once torch counts it
    assert fp.count_flops(F.scaled_dot_product_attention, q, q, q).flops == 2 * 2 * 2 * 4 * 4 * 8


def test_sdpa_backward_on_cpu_is_counted() -> None:
    q = torch.randn(1, 2, 4, 8, requires_grad=True)
    count = fp.count_flops(lambda: F.scaled_dot_product_attention(q, q, q).sum().backward())
    forward = 2 * 2 * 2 * 4 * 4 * 8
    assert count.by_op["_scaled_dot_product_flash_attention_for_cpu"] == forward
    assert count.by_op["_scaled_dot_product_flash_attention_for_cpu_backward"] >= 2 * forward


@pytest.mark.parametrize("device", ["cpu", "meta"])
@pytest.mark.parametrize("affine", [True, False])
def test_layer_norm_is_five_macs_per_element_with_affine(device: str, affine: bool) -> None:
    norm = torch.nn.LayerNorm(16, elementwise_affine=affine).to(device)
    x = torch.randn(3, 7, 16, device=device)
    assert fp.count_flops(norm, x).macs == (5 if affine else 4) * x.numel()


# -- the ViT against the closed form and the paper -------------------------------------------------


def closed_form_macs(
    pattern: fovit.Pattern, width: int, depth: int, registers: int, batch: int
) -> int:
    """A ViT forward's MACs in closed form, counted as "Look, Focus, Act" Table II counts them.

    Per block 12 T d^2 (QKV, output projection, the 4x MLP) + 2 T^2 d (the two attention
    matmuls), T tokens including registers, d the width; the linear patch embedding N (3 p^2) d;
    the LayerNorms at 5 MACs per element, 2 per block (README, "Profiling").
    """
    tokens = pattern.num_tokens + registers
    blocks = depth * (12 * tokens * width**2 + 2 * tokens**2 * width)
    embedding = pattern.num_tokens * 3 * pattern.token_size**2 * width
    norms = 2 * depth * 5 * tokens * width
    return batch * (blocks + embedding + norms)


@pytest.mark.parametrize("name", ["foveated", "coarse", "stt"])
def test_vit_count_matches_closed_form_exactly(name: str) -> None:
    pattern = fovit.get_pattern(name)
    spec = fp.WorkloadSpec(
        item=name, label=name, model="vit_tiny", batch=3, device=torch.device("meta")
    )
    workload = builtin.build_vit_forward(spec)
    with torch.inference_mode():
        count = fp.count_flops(workload.step)
    vit = fovit.create_vit("vit_tiny", pattern=name, final_norm=False)
    depth = len([m for m in vit.modules() if isinstance(m, torch.nn.LayerNorm)]) // 2
    assert count.macs == closed_form_macs(pattern, vit.embed_dim, depth, 1, batch=3)
    assert workload.tokens == pattern.num_tokens


def test_paper_command_matches_table_ii_within_one_percent(capsys: pytest.CaptureFixture) -> None:
    assert fp.main(["--paper", "--flops-only", "--format", "json", "--quiet"]) == 0
    table = json.loads(capsys.readouterr().out)
    gmacs = {record["pattern"]: record["gmacs"] for record in table["records"]}
    assert set(gmacs) == set(fp.PAPER_TABLE2_GMACS)
    for name, paper in fp.PAPER_TABLE2_GMACS.items():
        assert gmacs[name] == pytest.approx(paper, rel=0.01), name
    for record in table["records"]:
        assert record["gflops"] == pytest.approx(2 * record["gmacs"])
    assert table["header"]["batch"] == 64 and table["header"]["model"] == "vit_base"
    fine = next(r for r in table["records"] if r["pattern"] == "fine")
    assert fine["relative"]["gmacs"] == pytest.approx(
        1905.4 / 115.6, rel=0.01
    )  # first row: foveated


# -- memory tracking -------------------------------------------------------------------------------


def test_memory_tracker_counts_live_storages_until_freed() -> None:
    def work() -> torch.Tensor:
        a = torch.empty(1000, 250)  # 1 MB
        b = torch.empty(500, 250)  # 0.5 MB, alive together with a
        del a
        c = torch.empty(250, 250)
        del b
        return c.view(-1)  # a view: no new storage

    with fp.TensorMemoryTracker() as tracker:
        kept = work()
    assert tracker.peak == 1_500_000
    assert tracker.current == 250_000
    del kept
    assert tracker.current == 0


def test_memory_tracker_ignores_storages_that_existed_before() -> None:
    weight = torch.randn(100, 100)
    with fp.TensorMemoryTracker() as tracker:
        weight.mul_(2)  # in place: no allocation
        weight.view(-1)
    assert tracker.peak == 0


def test_tensor_bytes_counts_parameters_gradients_and_optimizer_state_once() -> None:
    layer = torch.nn.Linear(10, 20)
    params = 10 * 20 + 20
    assert fp.tensor_bytes([layer, layer.weight]) == 4 * params
    layer(torch.randn(3, 10)).sum().backward()
    optimizer = torch.optim.AdamW(layer.parameters())
    optimizer.step()
    # parameters + gradients + exp_avg + exp_avg_sq (+ two 0-d step counters)
    assert fp.tensor_bytes([layer, optimizer]) == 4 * 4 * params + 2 * 4


# -- measured runs (tiny, on CPU) ------------------------------------------------------------------


def test_profile_vit_measures_every_pattern() -> None:
    messages: list[str] = []
    records = fp.profile_vit(
        ["foveated", "fine"],
        model="vit_tiny",
        batch=2,
        device="cpu",
        iters=2,
        warmup=1,
        progress=messages.append,
    )
    assert [r.pattern for r in records] == ["foveated", "fine"]
    assert "[fine] counting FLOPs" in messages and "timing 2/2" in messages
    vit = fovit.create_vit("vit_tiny", pattern="foveated")
    weights_mib = sum(p.numel() * 4 for p in vit.parameters()) / fp.MIB
    for record in records:
        assert record.latency_ms > 0 and record.latency_iqr_ms >= 0
        assert record.images_per_s == pytest.approx(2 / (record.latency_ms / 1e3))
        assert record.gflop_per_s == pytest.approx(record.gflops / (record.latency_ms / 1e3))
        assert record.peak_mib > weights_mib
        assert record.sdpa_backend == "flash (CPU)"
    assert records[1].gmacs > 10 * records[0].gmacs


def test_train_and_foveate_workloads_run() -> None:
    train = fp.profile(
        "train", ["foveated"], model="vit_tiny", batch=2, device="cpu", iters=1, warmup=1
    )
    forward = fp.profile("vit", ["foveated"], model="vit_tiny", batch=2, flops_only=True)
    # backward costs about twice the forward (the patch embedding's input needs no gradient)
    assert 2.5 * forward[0].gmacs < train[0].gmacs < 3.1 * forward[0].gmacs
    vit_bytes = fp.tensor_bytes([fovit.create_vit("vit_tiny", pattern="foveated")])
    assert train[0].peak_mib * fp.MIB > 4 * vit_bytes  # weights, gradients, two AdamW moments
    tokenize = fp.profile("foveate", ["foveated", "fine"], batch=2, device="cpu", iters=1, warmup=0)
    assert [r.tokens for r in tokenize] == [20, 324]
    assert all(r.latency_ms > 0 and r.params_m == 0 for r in tokenize)


def test_custom_workload_registers_and_profiles() -> None:
    def build(spec: fp.WorkloadSpec) -> fp.Workload:
        layer = torch.nn.Linear(8, 8).to(spec.device)
        x = torch.randn(spec.batch, 8, device=spec.device)
        return fp.Workload(step=lambda: layer(x), tokens=1, params=72, images=spec.batch)

    fp.register_workload("test-linear", build, default_items=("one", "two"), overwrite=True)
    with pytest.raises(ValueError, match="already registered"):
        fp.register_workload("test-linear", build)
    records = fp.profile("test-linear", batch=5, device="cpu", iters=2, warmup=0)
    assert [r.pattern for r in records] == ["one", "two"]
    assert records[0].gmacs == 5 * 64 / 1e9 and records[0].params_m == 72e-6


def _plugin(name: str, value: str) -> importlib.metadata.EntryPoint:
    return importlib.metadata.EntryPoint(name, value, workloads.ENTRY_POINT_GROUP)


def test_policy_mode_without_provider_says_what_is_missing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(workloads, "_WORKLOADS", Registry("workload"))  # "policy" not loaded yet
    missing = _plugin("policy", "fovit_robot.no_such_policy_module:register")
    monkeypatch.setattr(workloads, "_plugins", lambda: {"policy": missing})
    with pytest.raises(fp.WorkloadUnavailableError, match="could not be imported.*pip install"):
        fp.profile("policy", flops_only=True)
    silent = _plugin("policy", "gc:collect")  # importable, callable, registers nothing
    monkeypatch.setattr(workloads, "_plugins", lambda: {"policy": silent})
    with pytest.raises(fp.WorkloadUnavailableError, match="register_workload\\('policy'"):
        fp.profile("policy", flops_only=True)


# -- plugins (entry points) ------------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[2]

PROBE_PLUGIN = """
import torch

from fovit import profile


def register():
    def build(spec):
        layer = torch.nn.Linear(4, 4).to(spec.device)
        x = torch.randn(spec.batch, 4, device=spec.device)
        return profile.Workload(step=lambda: layer(x), tokens=1, params=20, images=spec.batch)

    profile.register_workload("probe", build, default_items=("one",))
"""


def _declared_plugins() -> dict[str, str]:
    """The workload entry points that this checkout's pyproject.toml declares."""
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    return project["entry-points"][workloads.ENTRY_POINT_GROUP]


def test_installed_plugin_is_listed_unimported_and_loaded_on_first_use(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a distribution on sys.path declaring two workloads, as pip would install it
    (tmp_path / "fovit_probe_plugin.py").write_text(PROBE_PLUGIN)
    info = tmp_path / "fovit_probe_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: fovit-probe-plugin\nVersion: 0.1\n"
    )
    (info / "entry_points.txt").write_text(
        f"[{workloads.ENTRY_POINT_GROUP}]\n"
        "probe = fovit_probe_plugin:register\n"
        "probe-broken = fovit_probe_no_such_module:register\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(workloads, "_WORKLOADS", Registry("workload"))
    try:
        assert {"probe", "probe-broken"} <= set(fp.list_workloads())
        assert "fovit_probe_plugin" not in sys.modules  # listed without importing it
        records = fp.profile("probe", batch=3, flops_only=True)
        assert "fovit_probe_plugin" in sys.modules
        assert [r.pattern for r in records] == ["one"] and records[0].gmacs == 3 * 16 / 1e9
        with pytest.raises(fp.WorkloadUnavailableError, match="fovit_probe_no_such_module"):
            fp.profile("probe-broken", flops_only=True)
    finally:
        sys.modules.pop("fovit_probe_plugin", None)


def test_policy_workload_comes_from_the_declared_entry_point(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    declared = _declared_plugins()
    assert declared == {"policy": "fovit_robot.policy.profile:register"}
    plugins = {name: _plugin(name, value) for name, value in declared.items()}
    monkeypatch.setattr(workloads, "_plugins", lambda: plugins)
    monkeypatch.setattr(workloads, "_WORKLOADS", Registry("workload"))  # nothing registered yet
    argv = ["--what", "policy", "--patterns", "fov-act:infer", "--model", "vit_tiny"]
    assert fp.main([*argv, "--batch", "2", "--flops-only", "--format", "json", "--quiet"]) == 0
    (record,) = json.loads(capsys.readouterr().out)["records"]
    assert record["what"] == "policy" and record["pattern"] == "fov-act:infer"
    assert record["gmacs"] > 0 and record["tokens"] == fovit.get_pattern("foveated").num_tokens


def test_installed_entry_points_are_the_declared_ones() -> None:
    try:
        importlib.metadata.distribution("fovit")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("fovit is not installed (its entry points come from the installed metadata)")
    found = {point.name: point.value for point in workloads._plugins().values()}
    assert found == _declared_plugins(), (
        "the installed metadata is stale: pip install -e . --no-deps"
    )


def test_profile_and_policy_imports_stay_light() -> None:
    code = (
        "import sys, fovit_robot.policy\n"
        "assert 'fovit.profile' not in sys.modules\n"
        "import fovit.profile\n"
        "heavy = {'torch.utils.benchmark', 'torch.utils.cpp_extension'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert "CUDA" not in result.stderr  # torch.utils.cpp_extension's "No CUDA runtime" warning


# -- command line and output -----------------------------------------------------------------------


def test_json_pattern_file_and_formats(tmp_path, capsys: pytest.CaptureFixture) -> None:
    custom = fovit.patterns.grid((64, 96), 32, token_size=16)
    path = tmp_path / "wide.json"
    path.write_text(json.dumps(custom.to_dict()))
    base = ["--flops-only", "--model", "vit_tiny", "--batch", "2", "--quiet", "--patterns"]
    assert fp.main([*base, "foveated", str(path), "--format", "csv"]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    assert lines[0].startswith("what,pattern,tokens") and len(lines) == 3
    assert lines[2].split(",")[2] == str(custom.num_tokens)

    out = tmp_path / "table.md"
    assert fp.main([*base, "foveated", "fine", "--format", "markdown", "--out", str(out)]) == 0
    text = out.read_text()
    assert "| pattern | tokens |" in text and "(16.20x)" in text and "torch" in text
    assert not list(tmp_path.glob(".*tmp"))  # written through a temporary file, renamed

    assert fp.main([*base, "foveated", "fine"]) == 0
    table = capsys.readouterr().out
    header = [line for line in table.splitlines() if line.startswith("#")]
    rows = table.splitlines()[-2:]
    assert any("fvcore" in line for line in header) and "GMACs" in table
    assert rows[0].startswith("foveated") and rows[1].startswith("fine")
    assert len({len(row) for row in rows}) == 1  # aligned


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--patterns", "nope"], "unknown pattern 'nope'"),
        (["--batch", "0"], "batch must be an integer >= 1"),
        (["--device", "tpu9"], "device 'tpu9'"),
        (["--dtype", "int3"], "unsupported dtype"),
        (["--what", "dance"], "unknown workload 'dance'"),
        (["--patterns", "missing/file.json"], "does not exist"),
        (["--format", "xml"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_on_stderr_with_exit_2(argv, message, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        fp.main([*argv, "--quiet", "--flops-only"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_busy_cpu_warning_only_for_multithreaded_wall_clock(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    cpu = torch.device("cpu")
    monkeypatch.setattr(os, "getloadavg", lambda: (50.0, 50.0, 50.0))
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    torch.set_num_threads(2)
    assert "OMP_WAIT_POLICY=PASSIVE" in timing.busy_cpu_warning(cpu, "wall")
    assert timing.busy_cpu_warning(cpu, "cpu") is None
    monkeypatch.setenv("OMP_WAIT_POLICY", "passive")
    assert timing.busy_cpu_warning(cpu, "wall") is None
    monkeypatch.delenv("OMP_WAIT_POLICY")
    torch.set_num_threads(1)
    assert timing.busy_cpu_warning(cpu, "wall") is None
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    torch.set_num_threads(2)
    assert timing.busy_cpu_warning(cpu, "wall") is None


def test_work_without_counted_ops_is_zero() -> None:
    assert fp.count_flops(lambda: torch.zeros(3).relu().sum()) == fp.FlopCount(0, {})

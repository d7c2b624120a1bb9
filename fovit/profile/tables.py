"""Profile tables: the header of conventions and settings, and the text, Markdown, CSV and JSON
formats (ratios relative to the first row)."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
from collections.abc import Sequence
from typing import Any

import torch

from fovit.profile.records import RELATIVE_FIELDS, ProfileRecord, relative_to_first

__all__ = ["device_name", "format_records", "make_header"]


def device_name(device: torch.device) -> str:
    """A readable name of the device, e.g. "NVIDIA H100 80GB HBM3" or "AMD EPYC (2 threads)"."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    name = "CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as stream:
            for line in stream:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{name} ({torch.get_num_threads()} threads)"


def make_header(
    records: Sequence[ProfileRecord], settings: dict[str, Any], flops_only: bool
) -> dict[str, Any]:
    """The conventions and settings that a table's numbers depend on."""
    device = torch.device(settings["device"])
    backends = sorted({r.sdpa_backend for r in records if r.sdpa_backend})
    header = {
        "what": settings["what"],
        "model": settings["model"],
        "registers": settings["num_registers"],
        "final_norm": settings["final_norm"],
        "batch": settings["batch"],
        "dtype": str(settings["dtype"]).replace("torch.", ""),
        "device": device_name(device) if not flops_only else "none (FLOPs counted on meta tensors)",
        "torch": torch.__version__,
        "sdpa_backend": "+".join(backends) if backends else "n/a",
        "macs": "GMACs per batch, 1 fused multiply-add = 1 (fvcore; the paper's 'GFLOPs'); "
        "GFLOPs = 2 x GMACs; LayerNorm 5/element; softmax, GELU, adds not counted",
    }
    if not flops_only:
        clock = settings.get("clock", "wall")
        if device.type == "cuda":
            timer = "CUDA events + synchronize"
        else:
            timer = "wall time (perf_counter)" if clock == "wall" else "process CPU time"
        memory = (
            "torch.cuda.max_memory_allocated after reset_peak_memory_stats"
            if device.type == "cuda"
            else "tracked tensor storages (TensorMemoryTracker)"
        )
        header["timing"] = (
            f"{settings['warmup']} warm-up + {settings['iters']} timed calls per pattern, "
            "round-robin, "
            f"{timer} per call, median and IQR (torch.utils.benchmark.Measurement); "
            "inference_mode for forward-only workloads"
        )
        header["memory"] = f"peak MiB: resident tensors + peak allocated by one call ({memory})"
        if device.type == "cpu":
            policy = os.environ.get("OMP_WAIT_POLICY", "unset")
            header["threads"] = f"{torch.get_num_threads()} (OMP_WAIT_POLICY={policy})"
        if device.type == "cpu" and hasattr(os, "getloadavg"):
            header["load"] = (
                f"1-min load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs when done "
                "(other processes slow every pattern alike; compare ratios)"
            )
    return header


def _cell(value: float | None, ratio: float | None, digits: int) -> str:
    if value is None:
        return "-"
    text = f"{value:,.{digits}f}"
    return f"{text} ({ratio:.2f}x)" if ratio is not None else text


def _rows(records: Sequence[ProfileRecord], flops_only: bool) -> tuple[list[str], list[list[str]]]:
    columns = ["pattern", "tokens", "params (M)", "GMACs", "GFLOPs"]
    if not flops_only:
        columns += ["latency ms (median)", "IQR ms", "images/s", "peak MiB", "GFLOP/s"]
    rows = []
    for record, rel in zip(records, relative_to_first(records), strict=True):
        row = [
            record.pattern,
            _cell(record.tokens, rel["tokens"], 0),
            _cell(record.params_m, rel["params_m"], 2),
            _cell(record.gmacs, rel["gmacs"], 1),
            _cell(record.gflops, rel["gflops"], 1),
        ]
        if not flops_only:
            row += [
                _cell(record.latency_ms, rel["latency_ms"], 1),
                _cell(record.latency_iqr_ms, None, 1),
                _cell(record.images_per_s, rel["images_per_s"], 1),
                _cell(record.peak_mib, rel["peak_mib"], 0),
                _cell(record.gflop_per_s, rel["gflop_per_s"], 1),
            ]
        rows.append(row)
    return columns, rows


def format_records(
    records: Sequence[ProfileRecord],
    header: dict[str, Any],
    fmt: str = "text",
    flops_only: bool = False,
) -> str:
    """Render records as "text" (aligned), "markdown", "csv" or "json"; ratios to the first row."""
    if fmt == "json":
        payload = {
            "header": header,
            "records": [
                {**record.to_dict(), "relative": rel}
                for record, rel in zip(records, relative_to_first(records), strict=True)
            ],
        }
        return json.dumps(payload, indent=2) + "\n"
    if fmt == "csv":
        buffer = io.StringIO()
        for key, value in header.items():
            buffer.write(f"# {key}: {value}\n")
        names = [f.name for f in dataclasses.fields(ProfileRecord) if f.name != "flops_by_op"]
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(names + [f"{name}_rel" for name in RELATIVE_FIELDS])
        for record, rel in zip(records, relative_to_first(records), strict=True):
            values = [getattr(record, name) for name in names]
            writer.writerow(
                ["" if v is None else v for v in values + [rel[n] for n in RELATIVE_FIELDS]]
            )
        return buffer.getvalue()
    columns, rows = _rows(records, flops_only)
    if fmt == "markdown":
        lines = [f"- **{key}**: {value}" for key, value in header.items()]
        lines += ["", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        lines.append("\n(ratios in brackets: relative to the first row)")
        return "\n".join(lines) + "\n"
    if fmt != "text":
        raise ValueError(f"unknown format {fmt!r}; expected text, markdown, csv or json")
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(columns)]
    lines = [f"# {key}: {value}" for key, value in header.items()]
    lines.append("# ratios in brackets: relative to the first row")

    def line(cells: Sequence[str]) -> str:
        first = cells[0].ljust(widths[0])
        return "  ".join([first] + [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)])

    lines += [line(columns), line(["-" * w for w in widths])]
    lines += [line(row) for row in rows]
    return "\n".join(lines) + "\n"

"""Run a trainer and sample (wall s, CPU s of its process and children, trainer step) every 5 s.

``python monitor.py OUT.csv SOURCE STOP_AT -- COMMAND ...``: SOURCE is ``fovit:RUN_DIR`` (steps from
its log.jsonl) or ``lerobot:LOGFILE`` (the ``step:N`` lines of lerobot-train's log, which the
command's output is appended to; otherwise it goes to OUT.csv.log). With STOP_AT > 0 the command is
stopped once that step's checkpoint is written (both trainers resume it exactly).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path


def read(path: str | Path) -> str:
    with open(path, errors="ignore") as file:
        return file.read()


def cpu_seconds(pid: int) -> float:
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for child in [pid, *map(int, read(f"/proc/{pid}/task/{pid}/children").split())]:
        try:
            fields = read(f"/proc/{child}/stat").rsplit(")", 1)[1].split()
        except FileNotFoundError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def current_step(kind: str, where: str) -> int:
    try:
        if kind == "fovit":
            rows = [json.loads(line) for line in read(Path(where) / "log.jsonl").splitlines()]
            steps = [row["step"] for row in rows if "loss" in row]
            return steps[-1] if steps else 0
        found = re.findall(r"step:(\d+) ", read(where)[-200_000:])
        return int(found[-1]) if found else 0
    except (FileNotFoundError, ValueError):
        return 0


def checkpointed(kind: str, where: str, command: list[str], step: int) -> bool:
    if kind == "fovit":
        return (Path(where) / "checkpoints" / f"step_{step:08d}.safetensors").exists()
    out = re.search(r"--output_dir=(\S+)", " ".join(command))
    if out is None:
        return False
    last = Path(out.group(1)) / "checkpoints" / "last"  # re-pointed once a checkpoint is complete
    return last.resolve().name == f"{step:06d}" and (last / "training_state").is_dir()


def main() -> int:
    out, source, stop_at = sys.argv[1], sys.argv[2], int(sys.argv[3])
    command = sys.argv[sys.argv.index("--") + 1 :]
    kind, where = source.split(":", 1)
    with open(where if kind == "lerobot" else out + ".log", "a") as log, open(out, "a") as rows:
        proc = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        start = time.monotonic()
        while proc.poll() is None:
            try:
                sample = (
                    time.monotonic() - start,
                    cpu_seconds(proc.pid),
                    current_step(kind, where),
                )
                rows.write("{:.1f},{:.2f},{}\n".format(*sample))
                rows.flush()
            except (FileNotFoundError, ProcessLookupError):
                pass
            if stop_at and checkpointed(kind, where, command, stop_at):
                time.sleep(5)
                os.killpg(proc.pid, signal.SIGTERM)
                proc.wait()
                break
            time.sleep(5)
    print("exit", proc.returncode)
    return 0


if __name__ == "__main__":
    sys.exit(main())

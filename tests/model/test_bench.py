import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_train_bench_cpu_path_runs_a_tiny_config(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    args = [
        "--device",
        "cpu",
        "--fc",
        "4",
        "--latent",
        "8",
        "--resolution",
        "8",
        "--hidden",
        "8",
        "--seconds",
        "0.05",
        "--warmup",
        "1",
        "--out",
        str(tmp_path),
    ]
    subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "train_bench.py"), *args],
        env=env,
        check=True,
        capture_output=True,
        timeout=120,
    )
    result = json.loads((tmp_path / "results.json").read_text())
    (row,) = result["rows"]  # off CUDA only fp32 eager runs
    assert row["variant"] == "fp32 eager" and row["train_steps_per_s"] > 0 and row["inference_fps"] > 0
    assert "| fp32 eager |" in (tmp_path / "results.md").read_text()

#!/usr/bin/env bash
# One-shot GPU check of sb3-modt's training speed (issue 7's GPU path), for when a CUDA machine is lent.
#
#   bash benchmarks/performance/gpu_check.sh            # writes benchmarks/results/perf_gpu.md and prints it
#
# 1. a CUDA training step of MODT and MOTRDT in fp32 and bf16, checked finite and against the CPU loss;
# 2. benchmarks/performance/perf.py on CUDA at the paper's size (embed 256, 4 layers, 4 heads, K=20, batch 256):
#    ms per update, updates/s, projected wall time of a 1e5-update run (target: under 15 min on one
#    H100-class GPU), predict() for 1 and 16 envs, against Hugging Face's DecisionTransformerModel;
# 3. a short paper-size MODT run of 500 updates in bf16 timed end to end through learn().
# Needs torch with CUDA, and transformers for the reference (pip install -e .[bench]).
set -euo pipefail
cd "$(dirname "$0")/../.."
PY=${PYTHON:-python}
OUT=${OUT:-benchmarks/results}
mkdir -p "$OUT"
report="$OUT/perf_gpu.md"

{
  echo "# sb3-modt on CUDA"
  echo
  echo '```'
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>/dev/null || echo "nvidia-smi not found"
  "$PY" -c "import torch, sys; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'python', sys.version.split()[0])"
  echo '```'
  echo
  echo "## 1. one training step on CUDA"
  echo
  echo '```'
  "$PY" - <<'PY'
import numpy as np, torch as th, time
from sb3_modt import MODT, MOTRDT
from sb3_modt.data import TrajectoryDataset
assert th.cuda.is_available(), "no CUDA device"
rng = np.random.default_rng(0)
n = 20_000
terminals = np.zeros(n, dtype=bool); terminals[999::1000] = True
data = TrajectoryDataset.from_arrays(rng.normal(size=(n, 11)).astype(np.float32), rng.uniform(-1, 1, (n, 3)).astype(np.float32),
                                     rng.normal(1, 0.5, n).astype(np.float32), terminals, env_id="Hopper-v5", name="synthetic")
for cls in (MODT, MOTRDT):
    for precision in ("fp32", "bf16"):
        losses = {}
        for device in ("cpu", "cuda"):
            model = cls("TransformerPolicy", dataset=data, precision=precision, seed=0, device=device, batch_size=32,
                        policy_kwargs={"dropout": 0.0})
            losses[device] = model.train(1)["loss"]
        model = cls("TransformerPolicy", dataset=data, precision=precision, seed=0, device="cuda")
        model.train(3); th.cuda.synchronize()
        start = time.perf_counter(); model.train(20); th.cuda.synchronize()
        step = (time.perf_counter() - start) / 20
        assert np.isfinite(losses["cuda"]), losses
        print(f"{cls.__name__:7s} {precision}: first loss cpu {losses['cpu']:.4f} cuda {losses['cuda']:.4f}; "
              f"paper size {step * 1e3:.1f} ms/update, {1 / step:.1f} updates/s, 1e5 updates in {1e5 * step / 60:.1f} min")
PY
  echo '```'
  echo
  echo "## 2. benchmarks/performance/perf.py --device cuda"
  echo
  "$PY" benchmarks/performance/perf.py --device cuda --threads 8 --eval-steps 200 --repeats 20 --warmup 5 --gradient-steps 5
  echo
  echo "## 3. learn(): 500 paper-size MODT updates, bf16"
  echo
  echo '```'
  "$PY" - <<'PY'
import numpy as np, torch as th, time
from sb3_modt import MODT
from sb3_modt.data import TrajectoryDataset
rng = np.random.default_rng(0)
n = 100_000
terminals = np.zeros(n, dtype=bool); terminals[999::1000] = True
data = TrajectoryDataset.from_arrays(rng.normal(size=(n, 11)).astype(np.float32), rng.uniform(-1, 1, (n, 3)).astype(np.float32),
                                     rng.normal(1, 0.5, n).astype(np.float32), terminals, env_id="Hopper-v5", name="synthetic")
model = MODT("TransformerPolicy", dataset=data, precision="bf16", seed=0, device="cuda")
model.learn(20)
th.cuda.synchronize(); start = time.perf_counter()
model.learn(500, reset_num_timesteps=False)
th.cuda.synchronize(); elapsed = time.perf_counter() - start
print(f"500 updates in {elapsed:.1f} s: {500 / elapsed:.1f} updates/s; projected 1e5 updates: {1e5 * elapsed / 500 / 60:.1f} min "
      f"(target < 15 min); peak CUDA memory {th.cuda.max_memory_allocated() / 2**20:,.0f} MiB")
PY
  echo '```'
} 2>&1 | tee "$report"

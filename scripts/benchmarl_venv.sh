#!/usr/bin/env bash
# A separate virtualenv with BenchMARL 1.5.2 for the side-by-side runs of issue 23 (scripts/benchmarl_side_by_side.py).
# Kept out of the project's requirements: BenchMARL brings torchrl, tensordict, vmas and hydra, which tdec
# does not need. torch stays at the project's exact pin (a CPU wheel; any other spec pulls a CUDA build).
#
#   bash scripts/benchmarl_venv.sh [DIR]     # default DIR: .venv-benchmarl in the repository root
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
dir=${1:-$root/.venv-benchmarl}
python3.11 -m venv "$dir"
"$dir/bin/pip" install -q "torch==2.13.0" "benchmarl==1.5.2" "vmas==1.5.2" pettingzoo pymunk gymnasium scipy
# the world with walls' maps and distance fields (issue 40's side by side), at the project's pins
"$dir/bin/pip" install -q "PyYAML==6.0.4" "pillow==13.0.0" "scikit-fmm==2025.6.23"
# tdec's simulation core (pure Python, no ROS) so that BenchMARL can train on tdec's B, C and the walls world.
"$dir/bin/pip" install -q --no-deps -e "$root/tdec_sim"
"$dir/bin/python" -c "import benchmarl, torchrl, tensordict, vmas, tdec_sim; print('benchmarl', benchmarl.__version__, 'torchrl', torchrl.__version__, 'tensordict', tensordict.__version__, 'vmas', vmas.__version__)"

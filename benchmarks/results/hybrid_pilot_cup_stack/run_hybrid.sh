set -e
export OMP_NUM_THREADS=1
S=.venv/bin/sphinx-lab
date
$S generate --task cup_stack --backend pybullet --episodes 30 --out runs/pilot/cup_stack.h5 --workers 1 --no-progress
date
$S inspect runs/pilot/cup_stack.h5
$S train hybrid teach --dataset runs/pilot/cup_stack.h5 --out runs/pilot/cup_hybrid --threads 1 --waypoint.optim.steps None --waypoint.optim.epochs 140 --no-progress > runs/pilot/train.json
date
$S eval --ckpt runs/pilot/cup_hybrid --backend pybullet --episodes 20 --threads 1 --no-progress
date

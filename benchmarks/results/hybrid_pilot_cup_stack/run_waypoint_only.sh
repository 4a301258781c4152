set -e
export OMP_NUM_THREADS=1
S=.venv/bin/sphinx-lab
date
$S eval --ckpt runs/pilot/cup_hybrid --backend pybullet --episodes 50 --threads 1 --no-progress
date
$S generate --task cup_stack --backend pybullet --episodes 30 --demonstrator waypoint_only --max-attempts-factor 20 --out runs/pilot/cup_stack_wo.h5 --workers 1 --no-progress
date
$S inspect runs/pilot/cup_stack_wo.h5
$S train waypoint teach --dataset runs/pilot/cup_stack_wo.h5 --out runs/pilot/cup_wo --threads 1 --optim.steps None --optim.epochs 140 --policy.method sphinx --data.alpha 0.2 --no-progress > runs/pilot/train_wo.json
date
$S eval --ckpt runs/pilot/cup_wo --backend pybullet --episodes 50 --threads 1 --no-progress
date

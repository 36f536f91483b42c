# The Diffusion Policy baseline in the TwoArmLift and NutAssemblySquare cells: the same 50 scripted demonstrations
# as RAVEN and bc (twoarmlift-50demos, nutassemblysquare-50demos; collected as there, copied into runs/diffpo-45min/data),
# 45 minutes of training each (train.max_minutes), both trainings at once, one thread each.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks TwoArmLift NutAssemblySquare --demos 50 --policies diffpo \
  --conditions nominal world-frame --train-minutes 45 --batch-size 32 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/diffpo-45min

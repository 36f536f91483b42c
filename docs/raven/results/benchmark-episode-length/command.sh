# The committed checkpoints of stack-45min, diffpo-stack-curve-3x (its 1-budget run), stack-viewpoint-50demos,
# pickplacecan-50demos, nutassemblysquare-50demos, diffpo-stack-pickplacecan-50demos and
# diffpo-twoarmlift-square-45min (the runs directories of their command.sh files), evaluated again on the same 50 seeds at prior work's
# maximum episode length (eval.py --max-steps benchmark: 400 steps), two workers, one evaluation at a time.
set -e
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
ev() {  # run directory, task, output name, extra eval.py arguments
  local run=$1 task=$2 name=$3; shift 3
  python examples/raven/eval.py --checkpoint "$run" --task "$task" --episodes 50 --seed 100000 --workers 2 \
    --videos 0 --max-steps benchmark --out "$run/$name" "$@"
}
ev runs/stack-45min/runs/raven-Stack-50demos Stack eval-Stack-nominal-400steps
ev runs/stack-viewpoint/runs/raven-Stack-viewpoint-50demos Stack eval-Stack-viewpoint-400steps --viewpoint
ev runs/diffpo-Stack-1x Stack eval-Stack-nominal-400steps
ev runs/stack-45min/runs/bc-Stack-50demos Stack eval-Stack-nominal-400steps
ev runs/stack-viewpoint/runs/bc-Stack-viewpoint-50demos Stack eval-Stack-viewpoint-400steps --viewpoint
ev runs/stack-45min/runs/raven-Stack-50demos Stack eval-Stack-world-frame-400steps --world-frame
ev runs/pickplacecan/runs/raven-PickPlaceCan-50demos PickPlaceCan eval-PickPlaceCan-nominal-400steps
ev runs/square/runs/raven-NutAssemblySquare-50demos NutAssemblySquare eval-NutAssemblySquare-nominal-400steps
ev runs/diffpo-harder/runs/diffpo-PickPlaceCan-50demos PickPlaceCan eval-PickPlaceCan-nominal-400steps
ev runs/diffpo-45min/runs/diffpo-NutAssemblySquare-50demos NutAssemblySquare eval-NutAssemblySquare-nominal-400steps
for s in 00016800 00025200; do  # the baseline's 3-budget run (diffpo-stack-curve-3x) at two and three budgets
  python examples/raven/eval.py --checkpoint runs/diffpo-Stack-3x/checkpoints/step_$s --task Stack --episodes 50 \
    --seed 100000 --workers 2 --videos 0 --max-steps benchmark --out runs/diffpo-Stack-3x/eval-Stack-400steps-step$s
done
# added 2026-12-18: the Diffusion Policy baseline's 45-minute checkpoints of diffpo-stack-viewpoint-45min and
# diffpo-pickplacecan-45min (run with --workers 1 beside other jobs; seeded episodes give the same outcomes with any
# number of workers). The earlier 6000-step PickPlaceCan run's file is diffpo-6000steps-PickPlaceCan-nominal-400steps.json.
ev runs/diffpo-stack-viewpoint/runs/diffpo-Stack-viewpoint-50demos Stack eval-Stack-viewpoint-400steps --viewpoint
ev runs/diffpo-pickplacecan/runs/diffpo-PickPlaceCan-50demos PickPlaceCan eval-PickPlaceCan-nominal-400steps
# each result.json is copied here as <policy>-<task>-<condition>-400steps.json (diffpo-3x-step<N>-... for the
# 3-budget run's checkpoints); then
python docs/raven/results/benchmark-episode-length/table.py  # table.md

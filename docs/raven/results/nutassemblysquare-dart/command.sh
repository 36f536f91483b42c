#!/usr/bin/env bash
# How these directories were made (2026-12-23, the 2-core CPU, two jobs at a time with one thread each, commit 05bd201):
# RAVEN cpu-small (the preset as it is, k = 4) on NutAssemblySquare, 50 scripted demonstrations collected with the
# executed actions disturbed and the expert's recorded (DART, collect.py --action-noise; docs/raven/robosuite.rst),
# 45 minutes of training by the clock at batch 32, evaluated without any disturbance on the same 50 seeds
# (100000-100049) as every NutAssemblySquare cell, executing 8 steps of each chunk.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
common="--tasks NutAssemblySquare --demos 50 --policies raven --conditions nominal --train-minutes 45 --batch-size 32
        --eval-episodes 50 --workers 1 --jobs 1 --videos 1"
# noise-4mm/: 4 mm and 0.03 rad per axis, half a second correlation (collected first with two workers, then trained
# beside the collection of noise-8mm/ and that one's training)
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/square-dart4/data/NutAssemblySquare \
  --workers 2 --seed 0 --action-noise pos_std=0.004,rot_std=0.03,correlation_steps=10
python examples/raven/experiment.py $common --action-noise pos_std=0.004,rot_std=0.03,correlation_steps=10 \
  --out runs/square-dart4
# noise-8mm/: 8 mm and 0.05 rad per axis
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/square-dart8/data/NutAssemblySquare \
  --workers 1 --seed 0 --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10
python examples/raven/experiment.py $common --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 \
  --out runs/square-dart8
# noise-4mm/ also in a moved world frame (the same command with --conditions nominal world-frame resumes: only the new
# evaluation runs) and on 50 seeds it was not measured on (200000-200049), beside noise-8mm/'s evaluation:
python examples/raven/experiment.py $common --conditions nominal world-frame \
  --action-noise pos_std=0.004,rot_std=0.03,correlation_steps=10 --out runs/square-dart4
R=runs/square-dart4/runs/raven-NutAssemblySquare-50demos
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 200000 --workers 1 \
  --videos 1 --out $R/eval-NutAssemblySquare-nominal-seeds-200000
# baselines-8mm/: the bc floor (its preset's batch 64) and the Diffusion Policy baseline on noise-8mm/'s demonstrations,
# 45 minutes each, both trainings at once, one thread each (after noise-8mm/'s training)
mkdir -p runs/square-dart8-baselines && ln -sfn ../square-dart8/data runs/square-dart8-baselines/data
python examples/raven/experiment.py --tasks NutAssemblySquare --demos 50 --policies bc diffpo --conditions nominal \
  --train-minutes 45 --batch-size 32 --policy-set bc:train.batch_size=64 --eval-episodes 50 --workers 2 --jobs 2 \
  --videos 1 --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --out runs/square-dart8-baselines
# 2026-12-23/24 (the 2-core CPU, two trainings at once with one thread each and nothing else running, commit b3be77e):
# the 8 mm demonstrations collected again (the same 50 seeds, 14 of 64 expert episodes failed as before; two workers,
# so the files are numbered in another order and the dataset digest differs, the episodes in training's canonical
# order are the same), then two 45-minute trainings side by side:
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/data-n8/NutAssemblySquare \
  --workers 2 --seed 0 --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10
for n in noise-8mm-again noise-8mm-k2; do mkdir -p runs/$n && ln -sfn ../data-n8 runs/$n/data; done
# noise-8mm-again/: noise-8mm/'s command as it is (k = 4), on the quieter machine
python examples/raven/experiment.py $common --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 \
  --out runs/noise-8mm-again
# noise-8mm-k2/: two (noise, time) draws per observation instead of four (a cheaper step, more steps)
python examples/raven/experiment.py $common --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 \
  --policy-set raven:flow.samples_per_observation=2 --out runs/noise-8mm-k2
# both checkpoints also sampled from zero flow noise (the two evaluations side by side):
for n in noise-8mm-again noise-8mm-k2; do
  R=runs/$n/runs/raven-NutAssemblySquare-50demos
  python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 1 \
    --videos 1 --set flow.sample_noise_scale=0 --out $R/eval-NutAssemblySquare-nominal-zero-noise
done
# and both in a moved world frame (the experiment commands again with --conditions nominal world-frame: they resume,
# only the new evaluations run, side by side):
python examples/raven/experiment.py $common --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --out runs/noise-8mm-again
python examples/raven/experiment.py $common --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --policy-set raven:flow.samples_per_observation=2 \
  --out runs/noise-8mm-k2
# and the first of them on 50 other seeds and executing 4 steps of each chunk (side by side):
R=runs/noise-8mm-again/runs/raven-NutAssemblySquare-50demos
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 200000 --workers 1 \
  --videos 1 --out $R/eval-NutAssemblySquare-nominal-seeds-200000
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 1 \
  --videos 1 --set model.n_action_steps=4 --out $R/eval-NutAssemblySquare-nominal-4-steps
# 2026-12-24 (commit 6f77d60, the two evaluations side by side): both checkpoints re-planned every 2 steps with
# temporal ensembling (docs/raven/learning_speed.rst, "Re-planning with temporal ensembling"), the same 50 seeds:
for n in noise-8mm-again noise-8mm-k2; do
  R=runs/$n/runs/raven-NutAssemblySquare-50demos
  python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 1 \
    --videos 1 --set model.chunk_blending=ensemble --set model.n_action_steps=2 \
    --out $R/eval-NutAssemblySquare-nominal-ensemble-n2
done
# noise-8mm-2threads/ (2026-12-24, commit 4ed470c): the 8 mm command as it is (k = 4) as ONE training on both cores
# (two threads, nothing else running; 15676 steps in 45 minutes against 9556 for one thread beside another training),
# on the demonstrations of runs/data-n8/; evaluated with two workers, then in a moved world frame and on 50 other
# seeds (those two side by side, one worker each):
mkdir -p runs/noise-8mm-2threads && ln -sfn ../data-n8 runs/noise-8mm-2threads/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py $common --workers 2 \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --out runs/noise-8mm-2threads
python examples/raven/experiment.py $common --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --out runs/noise-8mm-2threads
R=runs/noise-8mm-2threads/runs/raven-NutAssemblySquare-50demos
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 200000 --workers 1 \
  --videos 1 --out $R/eval-NutAssemblySquare-nominal-seeds-200000
# noise-8mm-2threads-seed1/: the same, a second training seed (train.seed=1, which also draws other validation
# episodes); the machine's steal time was about 17% during it, so it reached 14248 steps:
mkdir -p runs/noise-8mm-2threads-seed1 && ln -sfn ../data-n8 runs/noise-8mm-2threads-seed1/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py $common --workers 2 \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --policy-set raven:train.seed=1 \
  --out runs/noise-8mm-2threads-seed1
python examples/raven/experiment.py $common --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --policy-set raven:train.seed=1 \
  --out runs/noise-8mm-2threads-seed1
# 2026-12-24 (commit a0f7c48, the two evaluations side by side, one worker each): both two-thread checkpoints at the
# benchmark's step limit (400, Diffusion Policy's and robomimic's for Square; the task's own horizon is 320), the same
# 50 seeds; the first 320 steps of every episode are those of the 320-step evaluation (no episode solved there fails):
for n in noise-8mm-2threads noise-8mm-2threads-seed1; do
  R=runs/$n/runs/raven-NutAssemblySquare-50demos
  python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 1 \
    --videos 1 --max-steps benchmark --out $R/eval-NutAssemblySquare-nominal-400-steps
done
# noise-8mm-2threads-seed2/ (2026-12-24, commit 31877db): the two-thread command with a third training seed (train.seed=2;
# alone on both cores, no steal time measured, 0.22 s per step that day: 12199 steps), its evaluations beside the test
# suite, then at the benchmark's 400 steps (two workers):
mkdir -p runs/noise-8mm-2threads-seed2 && ln -sfn ../data-n8 runs/noise-8mm-2threads-seed2/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py $common --workers 2 --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --policy-set raven:train.seed=2 \
  --out runs/noise-8mm-2threads-seed2
R=runs/noise-8mm-2threads-seed2/runs/raven-NutAssemblySquare-50demos
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 2 \
  --videos 1 --max-steps benchmark --out $R/eval-NutAssemblySquare-nominal-400-steps
# seed 100005 of it alone, one worker, at one and at two OpenMP threads (solved at step 143 both times, as in the
# 320-step evaluation; the 400-step evaluation above did not solve it):
for t in 1 2; do
  OMP_NUM_THREADS=$t python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 1 --seed 100005 \
    --workers 1 --videos 0 --max-steps 400 --out /tmp/s5-omp$t
done
# baseline-diffpo-2threads/ (2026-12-24, commit 31877db): the Diffusion Policy baseline on the same 8 mm
# demonstrations as one training on both cores (two threads, nothing beside it), RAVEN's two-thread setting:
mkdir -p runs/baseline-diffpo-2threads && ln -sfn ../data-n8 runs/baseline-diffpo-2threads/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py --tasks NutAssemblySquare --demos 50 --policies diffpo \
  --conditions nominal --train-minutes 45 --batch-size 32 --eval-episodes 50 --workers 2 --jobs 1 --videos 1 \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --out runs/baseline-diffpo-2threads
# and the first 6 episodes of noise-8mm-2threads-seed2/'s evaluation at both limits, two workers (worker 1 runs
# 100001, 100003, 100005: the 400-step evaluation's history of 100005); 100005 solved at step 143 at both:
for m in 320 400; do
  python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 6 --seed 100000 --workers 2 \
    --videos 0 --max-steps $m --out /tmp/hist-$m
done
# expert-arrives-2threads/ (2026-12-24, commit 0cfba32): the 8 mm demonstrations collected again with the expert's
# arrival checks measured against the disturbed target (raven.sim.experts.Expert.disturbance; docs/raven/robosuite.rst),
# the same 50 seeds (8 of 58 expert episodes failed: [6, 16, 19, 21, 22, 28, 30, 50]), then the two-thread command
# as it is, alone on both cores:
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/data-n8e/NutAssemblySquare \
  --workers 2 --seed 0 --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10
mkdir -p runs/expert-arrives-2threads && ln -sfn ../data-n8e runs/expert-arrives-2threads/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py $common --workers 2 --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --out runs/expert-arrives-2threads
# the expert's phases, seed by seed (30 seeds at 8 mm, 20 undisturbed; no rendering), at 8d0a281 (before: the parent
# of 0cfba32) and at 0cfba32 (after; the undisturbed lines are the same at both):
PYTHONPATH=examples/raven python docs/raven/results/nutassemblysquare-dart/expert_phases.py 0 30 0.008 0.05 \
  > docs/raven/results/nutassemblysquare-dart/expert-phases-8mm-after.txt   # -before.txt at 8d0a281
PYTHONPATH=examples/raven python docs/raven/results/nutassemblysquare-dart/expert_phases.py 0 20 \
  > docs/raven/results/nutassemblysquare-dart/expert-phases-undisturbed.txt
# expert-arrives-2threads-seed1/ (the same day, commit 0cfba32): the same command with a second training seed
# (train.seed=1), alone on both cores, its evaluations beside the test suite:
mkdir -p runs/expert-arrives-2threads-seed1 && ln -sfn ../data-n8e runs/expert-arrives-2threads-seed1/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py $common --workers 2 --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --policy-set raven:train.seed=1 \
  --out runs/expert-arrives-2threads-seed1
# expert-arrives-2threads-seed2/ (2026-12-24, commit 7426c57, on a fresh machine): the new demonstrations collected
# again with the command above (the same 8 failed seeds and 9996 frames; the dataset digest differs from the first
# collection's, bba53ef79681a995 -> 5b7d6e6eda1e19d3, because since ce81da6 every episode file also records the
# expert's arrival rule), then the same command with a third training seed (train.seed=2), alone on both cores:
mkdir -p runs/expert-arrives-2threads-seed2 && ln -sfn ../data-n8e runs/expert-arrives-2threads-seed2/data
OMP_NUM_THREADS=2 python examples/raven/experiment.py $common --workers 2 --conditions nominal world-frame \
  --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 --policy-set raven:train.seed=2 \
  --out runs/expert-arrives-2threads-seed2
# baselines-new-expert/ (the same day, commit 7426c57): the bc floor (batch 64) and the Diffusion Policy baseline on the same new demonstrations,
# 45 minutes each, both trainings at once, one thread each, as baselines-8mm/ on the old ones:
mkdir -p runs/baselines-new-expert && ln -sfn ../data-n8e runs/baselines-new-expert/data
OMP_NUM_THREADS=1 python examples/raven/experiment.py --tasks NutAssemblySquare --demos 50 --policies bc diffpo \
  --conditions nominal --train-minutes 45 --batch-size 32 --policy-set bc:train.batch_size=64 --eval-episodes 50 \
  --workers 2 --jobs 2 --videos 1 --action-noise pos_std=0.008,rot_std=0.05,correlation_steps=10 \
  --out runs/baselines-new-expert

# The same deployment / recording path on a simulated UR5e (robosuite), no hardware needed:
#   python examples/raven/deploy.py --checkpoint RUN --config examples/raven/configs/ur5_sim.yaml --max-steps 40
#   python examples/raven/record.py --config examples/raven/configs/ur5_sim.yaml --dataset /tmp/demos --episodes 2
backend: sim
rate_hz: 5
n_action_steps: 8
device: cpu

robot:
  name: robot0

sim:
  task: Lift
  robot: UR5e
  cameras: [agentview, robot0_eye_in_hand]
  height: 84
  width: 84
  seed: 0

safety:
  workspace_min: [-0.45, -0.40, 0.80]   # world frame of the robosuite table scene
  workspace_max: [0.35, 0.40, 1.30]
  max_translation_per_step: 0.04
  max_rotation_per_step: 0.25
  stale_frame_timeout_s: 1.0            # CPU rendering and inference are slow here
  sync_tolerance_s: 0.2

teleop:
  type: keyboard
  translation_step: 0.01
  rotation_step: 0.05

recording:
  dataset: /tmp/raven_sim_demos
  task: Lift
  max_episode_steps: 200

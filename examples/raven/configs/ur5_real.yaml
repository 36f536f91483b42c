# RAVEN on a real UR5 (the paper's setup, appendix G): Robotiq-85 gripper, a side RealSense D455 (agent view)
# and a wrist GoPro behind a UVC capture card (fisheye lens), both calibrated to one world frame.
# Check it with:  python examples/raven/deploy.py --checkpoint RUN --config THIS_FILE --dry-run --max-steps 20
backend: real
rate_hz: 5                  # the demonstrations' rate
n_action_steps: 8           # of the 16 predicted steps, executed before predicting again
device: cuda                # torch device of the policy (cpu works, slower)
calibration: calibration.yaml   # relative to this file: raven.real.calibration format

robot:
  name: robot0              # the robot's name in the dataset / policy
  type: ur5
  host: 192.168.1.10        # the controller's IP (remote control mode, RTDE enabled)
  stream_hz: 125            # servoL stream interpolating between the 5 Hz targets
  lookahead_time: 0.1
  gain: 300
  speed: 0.25               # moveL to home, m/s
  acceleration: 0.5
  home: [0.45, 0.0, 0.35, 0.0, 1.0, 0.0, 0.0]   # world TCP pose [x, y, z, qw, qx, qy, qz]: gripper pointing down

gripper:
  type: robotiq             # Robotiq URCap socket on the controller
  port: 63352
  speed: 255
  force: 100

cameras:                    # names must match the training data
  agentview:
    type: realsense
    serial: "123456789012"  # rs-enumerate-devices
    fps: 30
    intrinsics: calibration # or: device (the factory calibration)
  robot0_eye_in_hand:
    type: uvc
    device: /dev/video0     # the capture card carrying the GoPro's HDMI
    fps: 30
    fourcc: MJPG

safety:
  workspace_min: [0.20, -0.35, 0.02]   # world frame, metres: the 40 x 40 cm task area plus margins
  workspace_max: [0.75, 0.35, 0.50]
  max_translation_per_step: 0.03        # metres per 0.2 s step: 15 cm/s
  max_rotation_per_step: 0.20           # radians per step
  stale_frame_timeout_s: 0.3
  sync_tolerance_s: 0.05

teleop:
  type: keyboard            # keyboard | spacemouse
  translation_step: 0.01
  rotation_step: 0.05

recording:
  dataset: ../../../data/real/banana_picking   # relative to this file
  task: banana_picking
  max_episode_steps: 600

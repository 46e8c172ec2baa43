# ClickBot configuration. Every tunable lives here; defaults are the paper's.
# Validated by app/config.py (pydantic); a bad value stops with the file, the field and the reason.
# Any value can be overridden on the command line: clickbot --set servo.alpha=0.3 ...

robot:
  kind: sim                 # sim (pybullet process, started automatically) | hsr (real robot behind zenoh-bridge-ros2dds)
  namespace: ""             # optional zenoh key prefix, e.g. "bot1" -> bot1/hsrb/...
  topics:                   # ROS 2 topic names without the leading "/" (zenoh-bridge-ros2dds keys)
    hand_image: hsrb/hand_camera/image_raw
    head_rgb: hsrb/head_rgbd_sensor/rgb/image_rect_color
    head_depth: hsrb/head_rgbd_sensor/depth_registered/image_raw
    joint_states: hsrb/joint_states
    odom: hsrb/odom
    base_cmd: hsrb/command_velocity
    arm_cmd: hsrb/arm_trajectory_controller/command
    head_cmd: hsrb/head_trajectory_controller/command
    gripper_cmd: hsrb/gripper_controller/command
    gripper_grasp: hsrb/gripper_controller/grasp
  hand_camera:              # HSR hand camera intrinsics
    width: 640
    height: 480
    fx: 205.5
    fy: 205.5
    cx: 320.5
    cy: 240.5
    rate_hz: 25.0
  head_camera:
    width: 640
    height: 480
    f: 550.0
    rate_hz: 10.0
  gripper:
    max_opening_m: 0.135
    grasp_force_n: 10.0
  frame_timeout_s: 5.0      # a missing robot/sim is reported after this long, never a hang
  control:                  # driver-side whole-body QP (osqp) and closed loops
    rate_hz: 20.0           # QP solve + command publish rate
    damping: 0.001          # QP damping on arm joint velocities
    base_damping: 0.01      # base motion costs more than arm motion
    twist_hold_s: 0.3       # a move_camera twist lapses after this without a new call
    gain: 2.0               # 1/s, proportional gain of move_camera_by / move_base_relative
    max_angular_rad_s: 0.3  # camera rotation speed cap for move_camera_by
    base_speed_m_s: 0.2     # move_base_relative speed cap
    position_tolerance_m: 0.001
    angle_tolerance_rad: 0.005
    joint_tolerance: 0.01   # rad or m: go_to_pose / set_head reached
    stall_s: 1.0            # a closed loop without 20 % progress for this long gives up
    joint_limit_margin: 0.01  # rad or m: the QP keeps joints this far inside their limits
    held_min_opening_m: 0.004  # grasp: held when the fingers stayed at least this far apart

zenoh:
  mode: peer                # peer | client
  endpoint: tcp/127.0.0.1:7447   # the sim listens here; drivers connect here (for a real HSR: the bridge's router)
  multicast_scouting: false # loopback by default; enable to discover peers on a LAN
  shared_memory: true       # zenoh shared memory for large payloads between local processes

sim:
  scene: vosvs              # vosvs | clutter | cups | empty | person
  seed: 0
  mode: lockstep            # lockstep (deterministic, as fast as rendering allows) | realtime
  physics_hz: 240.0
  safety_stop_s: 0.2        # base and arm stop when no command arrived for this long (sim time)
  startup_timeout_s: 60.0
  state_rate_hz: 50.0       # joint_states + odom publish rate (sim time)
  head_camera: true         # render/publish the head RGB-D (off saves CPU)
  odom_drift: 0.0           # std of odometry's scale error per reset, e.g. 0.01 for wheel-like drift (0 = exact)
  max_speed: 1.0            # lockstep never faster than this many sim s per wall s (0 = as fast as possible)
  render_scale: 1.0         # 0.5 rasterises at half size and upsamples: ~2x cheaper frames, softer images

detector:
  confidence: 0.9           # paper: detections below 0.9 are ignored ...
  track_confidence: 0.35    # ... except that a target being tracked (Servo, Depth, Grasp, Place) is kept on a box of
                            # its label down to this score near its last box (servo.track_gate_px). Replayed on 4
                            # missions' 28 lost targets (`clickbot bench lost-targets`): 0.5 keeps 8, 0.35 keeps 17,
                            # with false boxes in 2 of their gates (1 at 0.5); 0.9 = the paper's rule
  label_scope: false        # true: a failure image teaches only its task's classes (a Servo view's unboxed bin is not
                            # "no bin"). Measured in session 9: the bin learned from 1 example instead of 2 (vosvs seed 2,
                            # 8 clicks for 13), but the pick views no longer teach that support blocks are no bin, and a
                            # placement Find took one for the bin (0.91): a silent misplacement. Off until Place checks it
  checkpoint_dir: runs/checkpoints
  iterations: 600           # box-classifier steps per update on cached RoI features (paper: 1,000 full-model GPU iterations)
  seed: 0
  samples: 128              # augmented training images per update (frozen backbone runs once on each; models/detector.py)
  rpn_iterations: 300       # proposal-net steps per update on the cached feature maps
  input_long: 640           # long image side fed to the network: 640 = full size. The find views' objects are
                            # 12-40 px; at 320 the fitted detector missed them even in its own training images (README)
  zoom: 2.0                 # a tracked target (Servo, Depth, Grasp, Place) whose last box is under zoom_below_px (sqrt(w h))
  zoom_below_px: 40.0       # and that the full frame missed is looked for again on the 1/zoom crop around it, scaled up to
                            # full size: twice the resolution. A mission's Servo/Depth failure images of a 10-15 px domino
                            # scored 0.01-0.02 full frame and 0.999-1.0 zoomed; but an early detector found a 30 px lego
                            # brick only full frame (0.997), so the crop is a second look; 1.0 = off (models/zoom.py)

find:
  n_poses: 8                # n kinematic poses, one image each
  sentry_period_s: 10.0
  pose: find_floor          # named pose of the first sweep image
  yaw_step_rad: 0.7853981633974483   # base turn between sweep images (8 x 45 deg looks all around)
  home_tolerance_m: 0.05    # pose 0 first drives the base back to the mission's first position when further than this

servo:
  discontinuity_px: 150.0   # failure: ||s - s_{t-1}||_1 above this
  max_missing: 20           # failure: no detection for this many consecutive steps
  track_gate_px: 20.0       # a weaker box (detector.track_confidence) counts within max(this, half the last box) px
  tolerance_depth_px: 10.0  # ||e|| below this before Depth
  tolerance_grasp_px: 5.0   # ||e|| below this before Grasp
  s_star: [320.5, 240.5]    # desired box centre (px)
  max_steps: 400
  stall_steps: 60           # give up (no example) when ||e|| has not shrunk by 10 % for this many steps
  hold_when_missing: true   # a step without detection keeps s_{t-1} (paper) and holds the camera still (no run-away on a stale e)

vs_learning:
  alpha: 0.5
  convergence: 1.0e-6       # ||L+_{t+1} - L+_t||_1 below this ends learning
  step_m: 0.05              # the 8 motions of {-5, 0, 5} cm in x and y
  max_updates: 200
  speed_m_s: 0.05           # camera speed of each learning motion (paper: 13 motions in 13.3 s)

depth:
  stop_m: 0.2               # done when the estimate is within this
  aggregate_every_m: 0.05   # keep the latest estimate every 0.05 m of motion; median for grasping
  speed_m_s: 0.05
  max_missing: 3            # failure F: the detection is gone this many frames in a row
  max_travel_m: 1.0         # give up (no example) after advancing this far
  min_estimates: 3          # done only with estimates from this many 0.05 m steps of motion
  min_travel_m: 0.15        # ... and only after advancing this far (noisy boxes of a thin object over a few cm
                            # gave 0.03 m for a 0.3 m depth)
  min_growth_fraction: 0.5 # ... and once the boxes grew at least half of what the estimate implies (13 -> 15 px
                            # over 0.16 m gave 0.14 m for 0.43 m, and the fingers closed above the domino)
  settle_m: 0.03            # ... and once the estimated object point moved less than this over the last 0.05 m of
                            # approach: on noisy 11-45 px boxes Box_LS rises toward the truth as the boxes grow, and
                            # Depths stopped while it still rose 5-17 cm per 5 cm ended with the fingers closing
                            # above the object (4 of 4 such closings in two missions); every Depth on ground-truth
                            # boxes had settled within 3 mm (models/depth.py ActiveDepthEstimator.settled; 0 = off)
  unsettled_stop_m: 0.13    # ... but settled or not, done once the estimate is within this (fingertips are 0.10 m ahead)
  grasp_estimate: final     # depth for grasping: median (paper: median of the latest estimate per 5 cm) |
                            # final (the last estimate = Box_LS on the whole approach; measured closer, README)
  method: box_ls            # box_ls (ODMD's, box sizes only) | fits (median of three pinhole fits that also use the box
                            # centres and mute a box that does not fit) | hybrid (fits + the ODMD-trained network);
                            # models/depth_methods.py; compare them on missions' Depths: clickbot bench depth-replay

grasp:
  above_m: 0.16             # camera this far above the estimated depth before grasp planning
  rotate_rad: 1.5707963267948966
  lift_m: 0.2
  rotate_steps: 6           # views while rotating through rotate_rad
  max_missing: 3            # failure F: the detection is gone this many frames in a row
  held_min_opening_m: 0.005 # after the lift, fingers further apart than this = held
  tip_below_top_m: 0.015    # lowered to the estimated depth: fingertips pass it by this much ...
  depth_error_px: 4.0       # ... plus depth * this / (box size at the end of Depth, px): Box_LS put a standing domino's
                            # top 3.7 cm short on 25 px boxes (0.200 m for 0.237) and 1.5 cm left the fingers 4 mm over
                            # it; big boxes need no deep reach (models/grasp.py fingertip_pass_m). 4 px is the learned
                            # detector's error: ground-truth-box ablations use 0 (a lying 2 cm marker's reach hit its support)
  floor_clearance_m: 0.005  # ... but the fingertips stay this far above the floor (odom z = 0): reaching into it beside
                            # a 2 cm marker stalled the lowering and the fingers closed on nothing
  contact_tolerance_m: 0.002   # lowering that ends this much short stopped on contact (support or object top) ...
  contact_backoff_m: 0.005  # ... and backs off this far before closing,
  contact_clear_m: 0.02     # ... lifting this far clear first (a 5 mm move from the pressed pose stalls)
  descent_error_px: 6.0     # the descent to above_m is checked by the box's growth, each box this much off at worst:
                            # a box that grew so much the object must be nearer than the fingertips fails the grasp
                            # (the boxes are not both the object's) instead of servoing sideways into it.
                            # 6 px: on 31 grasps of nine missions only the swept-off marker's growth said so (0.064 m);
                            # every other one allowed at least 0.126 m (models/grasp.py farthest_distance_from_growth)

  locate_top: true          # move the gripper over the object's top as the rotation views triangulate it (the camera
                            # turns about the gripper axis 6 cm beside it: views up to 8.5 cm apart) and lower to its depth;
                            # learned-box Depths were 1-5 cm short and the closings 1.4-4.3 cm beside the object
  locate_min_baseline_m: 0.03   # ... only from views this far apart across the line of sight,
  locate_max_rms_px: 4.0    # ... whose box centres reproject to one point within this (else Depth's estimate),
  locate_max_rms_fraction: 0.04  # ... or within this share of the median box size where that is more (a cracker box's
                            # consistent 80-190 px rotation boxes were 5.5 px rms: side faces and partial boxes scale)
  locate_max_shift_m: 0.3   # ... and only when the fix moves the gripper less than this (Depths on learned clutter
                            # boxes came out up to 26 cm short: `clickbot bench depth-replay`, README)
  relocate_beyond_m: 0.05   # a top located this much below grasp.above_m: the camera goes over it, down to above_m,
                            # and turns back through the views once more for the plan and the final fix
  disagreeing_views_fail: true  # rotation boxes whose centres triangulate to no point (over locate_max_rms_px even
                            # without the worst view) are a Grasp failure F: the view goes to annotation. Every such
                            # grasp of two learned clutter runs closed on nothing, which teaches nothing

tfod:
  store_dir: runs/tfod
  seconds_per_box: 7.0      # annotation cost booked per box (paper)
  images_per_update: 1      # one failure image with task objects annotated per update (paper)
  add_negatives: true

annotation:
  host: 127.0.0.1
  port: 8765
  token: ""                 # required when host is not loopback
  allow_new_classes: true   # a typed new class name is accepted (the robot meets new objects)

place:
  variant: bin              # bin | bin-by-colour | moving-bin | person (hot-swappable: clickbot swap place VARIANT)
  bin_prefix: bin           # detector labels starting with this are bins
  person_label: person
  tolerance_px: 10.0        # servo the bin under the gripper to this before releasing
  max_attempts: 3
  hidden_steps: 3           # the target gone this many frames right next to the gripper = hidden by the held object:
                            # finish the last few cm open loop (pinhole at the depth guess), then release
  release_above_rim_m: 0.08 # then lower the fingertips to this above the rim (triangulated from the servo's sideways
                            # motion: the box centre shifts f dx / Z) before opening: a release from the find pose
                            # dropped objects 0.5 m and they bounced out
  min_baseline_m: 0.03      # less sideways motion than this: no rim depth, release where the servo ended

mission:
  max_attempts: 3           # passes in a row without a TFOD update before an object is skipped
  max_passes_per_object: 12
  max_errors_in_row: 5      # passes in a row that failed on a robot error (a move timed out) end the mission: stuck
  lplus_file: runs/lplus.npy            # learned L+ (6x2), learned once and reused
  swap_file: runs/swap_place.json       # `clickbot swap place` also writes here; the runner watches it
  oracle_min_visible: 0.3   # the sim oracle boxes objects at least this visible
  sim_mode: realtime        # the simulator a mission starts runs in real time, like the robot
  fit_recipe: full          # detector recipe per TFOD update: full (detector section) | fast (CI-sized missions)
  sim_keep_targets: 0       # sim only: keep this many task objects, move the rest away (0 = all; CI-sized runs)
  sim_keep_labels: []       # sim only: keep just these task objects, e.g. [domino] (focused runs)
  detector: learned         # learned (TFOD) | oracle (sim ground-truth boxes: benchmark ablation of detection)

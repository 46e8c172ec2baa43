# ClickBot configuration. Every tunable lives here; defaults are the paper's where it gives one.
# Each section is validated by the part that reads it (its config.py: drivers/, sim_driver/, models/,
# behaviours/, app/); app/config.py composes them. A bad value stops with the file, the field and the reason.
# Any value can be overridden on the command line: clickbot --set servo.alpha=0.3 ...
# Why a value is what it is (measurements, runs): docs/experiments/config-rationale.md

robot:                      # the robot and its driver (owned by drivers/config.py)
  kind: sim                 # sim (pybullet process, started automatically) | hsr (real HSR via zenoh-bridge-ros2dds)
  namespace: ""             # zenoh key prefix, e.g. "bot1" -> bot1/hsrb/... ("" = none)
  topics:                   # ROS 2 topic names without the leading "/" (= zenoh-bridge-ros2dds keys)
    hand_image: hsrb/hand_camera/image_raw # hand camera image (sensor_msgs/Image, rgb8)
    head_rgb: hsrb/head_rgbd_sensor/rgb/image_rect_color # head RGB-D colour image (sensor_msgs/Image)
    head_depth: hsrb/head_rgbd_sensor/depth_registered/image_raw # head RGB-D depth image (sensor_msgs/Image, 32FC1, m)
    joint_states: hsrb/joint_states # joint positions, velocities, efforts (sensor_msgs/JointState)
    odom: hsrb/odom         # base odometry (nav_msgs/Odometry)
    base_cmd: hsrb/command_velocity # omni base velocity command (geometry_msgs/Twist, m/s, rad/s)
    arm_cmd: hsrb/arm_trajectory_controller/command # arm command (trajectory_msgs/JointTrajectory)
    head_cmd: hsrb/head_trajectory_controller/command # head pan/tilt command (trajectory_msgs/JointTrajectory)
    gripper_cmd: hsrb/gripper_controller/command # gripper opening command (trajectory_msgs/JointTrajectory)
    gripper_grasp: hsrb/gripper_controller/grasp # force grasp command (force limit, N)
  hand_camera:              # hand camera intrinsics and rate
    width: 640              # image width, px
    height: 480             # image height, px
    fx: 205.5               # focal length x, px
    fy: 205.5               # focal length y, px
    cx: 320.5               # principal point x, px
    cy: 240.5               # principal point y, px
    rate_hz: 25.0           # frame rate, Hz
  head_camera:              # head RGB-D camera (principal point at the image centre)
    width: 640              # image width, px
    height: 480             # image height, px
    f: 550.0                # focal length, px
    rate_hz: 10.0           # frame rate, Hz
  gripper:                  # parallel gripper
    max_opening_m: 0.135    # finger separation fully open, m
    grasp_force_n: 10.0     # force limit of a force grasp, N
  frame_timeout_s: 5.0      # s: a missing robot/sim is reported after this long, never a hang
  link_lost_s: 1.5          # s without a joint state or odometry: the mission pauses (its pass stops, the
                            # robot is told to stop) and goes on from Find once the robot is back
  control:                  # driver-side whole-body QP (osqp) and closed-loop motions
    rate_hz: 20.0           # QP solve + command publish rate, Hz
    damping: 0.001          # QP damping weight on arm joint velocities
    base_damping: 0.01      # QP damping weight on base velocities (base motion costs more than arm motion)
    twist_hold_s: 0.3       # s: a move_camera twist lapses after this without a new call
    gain: 4.0               # 1/s, proportional gain of move_camera_by / move_base_relative
    camera_speed_m_s: 0.1   # m/s, move_camera_by speed cap where the caller gives none
    max_angular_rad_s: 0.6  # rad/s, camera rotation speed cap of move_camera_by
    base_speed_m_s: 0.25    # m/s, move_base_relative speed cap (the base does 0.3)
    position_tolerance_m: 0.001 # m: a closed-loop move is done within this distance ...
    angle_tolerance_rad: 0.005 # rad: ... and within this angle
    joint_tolerance: 0.01   # rad or m: go_to_pose / set_head reached
    stall_s: 1.0            # s: a closed loop without 20 % progress for this long gives up
    joint_limit_margin: 0.01 # rad or m: the QP keeps joints this far inside their limits
    held_min_opening_m: 0.004 # m: the driver reports a force grasp held when the fingers stay this far apart

zenoh:                      # zenoh session (owned by drivers/config.py)
  mode: peer                # zenoh session mode: peer | client
  endpoint: tcp/127.0.0.1:7447 # the sim listens here; drivers connect here (for a real HSR: the bridge's router)
  multicast_scouting: false # discover peers by multicast on the LAN (false: loopback endpoint only)
  shared_memory: true       # zenoh shared memory for large payloads between local processes

sim:                        # the pybullet simulator (owned by sim_driver/config.py)
  scene: vosvs              # vosvs | clutter | cups | empty | person
  seed: 0                   # scene seed (objects, floor texture, lighting)
  mode: lockstep            # lockstep (deterministic, as fast as rendering allows) | realtime (follows the wall clock)
  physics_hz: 240.0         # physics steps per sim second, Hz
  safety_stop_s: 0.2        # s of sim time: base and arm stop when no command arrived for this long
  startup_timeout_s: 60.0   # s: starting the sim process fails after this long without its ready line
  state_rate_hz: 50.0       # joint_states + odom publish rate, Hz (sim time)
  head_camera: true         # render and publish the head RGB-D (false saves CPU)
  odom_drift: 0.0           # std of odometry's scale error per reset, unitless (0 = exact; 0.01 = wheel-like drift)
  max_speed: 1.0            # lockstep runs at most this many sim s per wall s (0 = as fast as possible)
  render_scale: 1.0         # rasterise at this fraction of the camera size, then upsample (1.0 = full size)

detector:                   # the few-shot detector (owned by models/config.py)
  confidence: 0.9           # score cut, 0-1: detections below it are ignored (paper: 0.9)
  track_confidence: 0.35    # score cut, 0-1, for a tracked target near its last box (Servo..Place; 0.9 = the paper's rule)
  label_scope: false        # true: a failure image teaches only its task's classes, not that other classes are absent
  checkpoint_dir: runs/checkpoints # checkpoint folder (missions and `clickbot annotate` write <tfod store>/checkpoints)
  iterations: 600           # box-classifier steps per TFOD update, on cached RoI features
  seed: 0                   # random seed of a fit (augmentation, initialisation)
  samples: 128              # augmented training images per update (the frozen backbone runs once on each)
  rpn_iterations: 300       # proposal-net steps per update, on the cached feature maps
  recent_images: 4          # the store's newest images (the last failures) are each drawn at least ...
  recent_views: 16          # ... this many times in an update's samples, however big the store (0 = uniform)
  fit_threads: 2            # CPU threads of an update (inference runs on 1; the robot waits while it fits)
  input_long: 640           # px, long image side fed to the network (640 = the full hand-camera frame)
  zoom: 2.0                 # zoom factor of the second look at a small tracked target the frame missed (1.0 = off)
  zoom_below_px: 40.0       # px, sqrt(w h): a tracked target whose last box is under this gets the zoomed second look

find:                       # Find task (owned by behaviours/config.py)
  n_poses: 8                # Find images, one per base heading; failure F when none has a detection
  sentry_period_s: 10.0     # s between Finds in sentry mode
  pose: find_floor          # named arm/head pose of the first sweep image
  yaw_step_rad: 0.7853981633974483 # rad, base turn between sweep images (8 x 45 deg looks all around)
  home_tolerance_m: 0.05    # m: pose 0 drives the base back to the mission's first position when farther than this
  home_back_off_m: 0.2      # m: when the straight way back is blocked, the base first steps back this far (0 = off)
  camera: hand              # hand: the base-turn sweep of the hand camera | head: the head RGB-D sweep and map,
                            # which replaces Depth (the paper's dynamic experiments; behaviours/head_find.py)
  head_poses: [[0.0, -0.7], [0.9, -0.6], [-0.9, -0.6], [1.7, -0.5], [-1.8, -0.5]] # rad (pan, tilt): head Find's n poses
  head_arm_pose: go         # named arm pose of a head Find: the arm out of the head camera's view
  merge_radius_m: 0.15      # m: a head sighting this near a mapped one of its label is that one seen again
  approach_height_m: 0.45   # m: GoToMapped lowers the hand camera to this above the mapped point
  targets: []               # class names Find looks for, the task's objects (empty: every class the detector knows
                            # but the placement labels); bench vosvs sets each trial's three
  vantages_m: [[0.0, 0.45], [0.0, -0.45]] # m (x forward, y left of the mission's first pose): tidy-up: places Find
                            # sweeps from in turn once the scene is clear from where it stands but for learned
                            # objects not tidied (one hidden behind another); [] = the first place only

servo:                      # visual servo (owned by models/config.py)
  discontinuity_px: 150.0   # px: failure F when ||s - s_{t-1}||_1 is above this (paper)
  max_missing: 20           # steps: failure F after this many consecutive steps without detection (paper)
  track_gate_px: 20.0       # px: a weaker box (detector.track_confidence) counts within max(this, half the last box)
  tolerance_depth_px: 10.0  # px: ||e|| below this ends Servo before Depth (paper)
  tolerance_grasp_px: 5.0   # px: ||e|| below this before Grasp (paper)
  s_star: [320.5, 240.5]    # px, desired box centre s* (x, y)
  max_speed_m_s: 0.15       # m/s, camera speed cap of -L+ e (Servo, Grasp's and Place's servos)
  max_steps: 400            # servo steps before giving up (no example)
  stall_steps: 60           # steps: give up (no example) when ||e|| has not shrunk by 10 % for this many
  hold_when_missing: true   # a step without detection keeps s_{t-1} (paper) and holds the camera still
  lost_small_px: 20.0       # px: Servo only: a target lost while its box (sqrt(w h)) was smaller than this is
                            # approached along the optical axis instead (0 = always hold still)
  lost_approach_m: 0.25     # m: ... at most this far (at servo.max_speed_m_s), while it stays missing
  lost_floor_m: 0.35        # m: ... and never nearer the floor than this along the optical axis

vs_learning:                # learning L+ (owned by models/config.py)
  alpha: 0.5                # update rate of the L+ update, 0-1 (paper)
  convergence: 1.0e-6       # ||L+_{t+1} - L+_t||_1 (entrywise) below this ends learning (paper)
  step_m: 0.05              # m, size of the 8 motions of {-step, 0, step} in x and y (paper: 5 cm)
  max_updates: 32           # L+ updates before learning stops unconverged (4 cycles of the 8 motions,
                            # back at the start pose; bench vs-learning counts with its own --max-updates)
  speed_m_s: 0.05           # m/s, camera speed of each learning motion

depth:                      # Depth task (owned by behaviours/config.py)
  stop_m: 0.2               # m: done when the estimate is within this (paper)
  aggregate_every_m: 0.05   # m of approach per kept estimate (the latest in each bin; paper: 0.05)
  speed_m_s: 0.08           # m/s, camera approach speed
  max_missing: 3            # frames: failure F when the detection is gone this many in a row
  max_travel_m: 1.0         # m: give up (no example) after advancing this far
  min_estimates: 3          # done only with estimates from this many aggregate_every_m steps of motion ...
  min_travel_m: 0.15        # m: ... and only after advancing this far
  min_growth_fraction: 0.5  # 0-1: ... and once the boxes grew this share of what the estimate implies (0 = off)
  settle_m: 0.03            # m: ... and once the estimated point moved less than this over the last 0.05 m (0 = off)
  unsettled_stop_m: 0.13    # m: ... but, settled or not, done once the estimate is within this, and Box_LS on the
                            # widths alone and on the heights alone agrees
  grasp_estimate: final     # depth for grasping: median of the kept estimates (paper) | final (the last estimate)
  method: box_ls            # estimator: box_ls (ODMD's, box sizes only) | fits (pinhole fits) | hybrid (fits + network)

grasp:                      # Grasp task (owned by behaviours/config.py)
  above_m: 0.16             # m: camera this far above the estimated depth before grasp planning (paper)
  rotate_rad: 1.5707963267948966 # rad the camera turns through for the grasp views (pi/2, paper)
  lift_m: 0.2               # m lifted after closing
  rotate_steps: 6           # views kept while rotating through rotate_rad (the frames nearest evenly spaced angles)
  rotate_speed_rad_s: 0.4   # rad/s: the camera turns through rotate_rad in one motion at this speed
  max_missing: 3            # frames: failure F when the detection is gone this many in a row (servo under the gripper)
  rotate_max_gap_rad: 0.5235987755982988 # rad: failure F while rotating when the object goes undetected over this much turn (pi/6)
  held_min_opening_m: 0.005 # m: after the lift, fingers farther apart than this = held
  tip_below_top_m: 0.015    # m: lowered to the estimated depth, the fingertips pass it by this ...
  depth_error_px: 4.0       # px: ... plus depth * this / (box size at the end of Depth, px) (0 = flat tip_below_top_m)
  reach_width_fraction: 0.5 # ... and at least tip_below_top_m + this * the planned closing width (0 = off), up to
                            # 1 cm short of the finger length
  floor_clearance_m: 0.005  # m: ... but the fingertips stay this far above the floor (odom z = 0)
  contact_tolerance_m: 0.002 # m: a lowering that ends this much short stopped on contact (support or object top) ...
  contact_backoff_m: 0.005  # m: ... and backs off to this above the stop before closing,
  contact_clear_m: 0.02     # m: ... lifting this far clear first
  blocked_within_m: 0.005   # m: a closing that moves the fingers less than this is blocked (what is between them
                            # is as wide as the opening): open, rise contact_clear_m, turn a quarter, close again
  descent_error_px: 6.0     # px: box-size error allowed when the box's growth checks the descent to above_m

  locate_top: true          # triangulate the object's top from the rotation views, go over it and lower to its depth
  locate_min_baseline_m: 0.03 # m: ... only from views this far apart across the line of sight,
  locate_max_rms_px: 4.0    # px: ... whose box centres reproject to one point within this (else Depth's estimate),
  locate_max_rms_fraction: 0.04 # 0-1: ... or within this share of the median box size where that is more,
  locate_max_rms_worst_out_px: 0.0 # px: ... or, leaving their worst view out, within this (0: off; over it they disagree)
  locate_max_left_out: 3    # views: ... leaving out up to this many whose boxes are off (at least 4 views kept)
  locate_max_shift_m: 0.3   # m: ... and only when the fix moves the gripper less than this
  relocate_beyond_m: 0.05   # m: a top located this much below above_m: go over it, down to above_m, and look again
  disagreeing_views_fail: true # rotation boxes that locate no point (locate_max_rms_*): failure F
  close_reach_m: 0.012      # m: CloseAtDepth (bench vosvs) closes with the fingertips this far past the estimated top
  close_locate_top: true    # CloseAtDepth closes where Grasp would: over the top its quarter turn locates (false: Depth's estimate)

tfod:                       # TFOD store (owned by app/config.py)
  store_dir: runs/tfod      # folder of the TFOD store (images/, store.json, checkpoints/)
  seconds_per_box: 7.0      # s of annotation booked per box when the annotator gives no time (paper)
  images_per_update: 1      # failure images with task objects annotated per TFOD update (paper)
  add_negatives: true       # failure images without task objects are added as true negatives
  updates: true             # false: no TFOD (the paper's ablation): a failure saves, annotates and refits nothing;
                            # a failed task is retried, a Find failure ends the mission

annotation:                 # annotation page and monitor (owned by app/config.py)
  host: 127.0.0.1           # address the page binds to
  port: 8765                # TCP port of the page
  token: ""                 # access token; required when host is not loopback
  allow_new_classes: true   # a class name typed on the page is accepted as a new class

place:                      # Place task (owned by behaviours/config.py)
  variant: bin              # bin | bin-by-colour | moving-bin | person (hot-swappable: clickbot swap place VARIANT)
  bin_prefix: bin           # detector labels starting with this are bins
  person_label: hands       # detector label the person variant hands the object to: the open hands held out
  tolerance_px: 10.0        # px: servo the target under the gripper to this before releasing; a servo ending
                            # farther from its rim's centre (over the inner half of its box) moves the rest open loop
  max_attempts: 3           # Place tries per held object (PlaceRetry)
  hidden_steps: 3           # frames: target gone this many next to the gripper = hidden by the held object
  whole_box_share: 0.95     # 0-1: a bin box at least this share of its median rim box seen away from the held object
                            # (both axes) shows the whole bin; the servo ending on a narrower one moves the rest
                            # open loop from the last whole one
  release_above_rim_m: 0.08 # m: fingertips lowered to this above the triangulated rim before opening
  min_baseline_m: 0.03      # m: less sideways motion than this gives no rim depth: release where the servo ended
  check_landing: true       # after a release into a bin the risen hand camera looks: an object seen only outside
                            # the bin's box is not placed, and the next pass picks it again; a hold found lost at
                            # the release is placed only if seen inside the bin's box (it fell in on the way down)
  min_bin_size_m: 0.3       # m: the placement Find takes no bin box whose longer side spans less than this where its
                            # centre's ray meets the floor (0 = off): a false bin on a small object is no place to release
  bin_radius_m: 0.2         # m: head map: an object mapped this near a bin is in it (tidied)
  standoff_m: 0.55          # m: head map: GoToMapped stops the hand camera this far beside a placement target

mission:                    # missions (owned by app/config.py)
  max_attempts: 3           # an object's failed passes without a TFOD update (in all, updates between
                            # do not reset it) before it is skipped
  max_passes_per_object: 12 # passes in all before an object is skipped
  max_errors_in_row: 5      # passes in a row failed on a robot error (a move timed out) end the mission
  max_updates_in_row: 3     # TFOD updates of the same task in a row on one object (annotated each time, never
                            # getting past it; other objects' passes between do not break the row): skip it
  revisit_skipped: true     # tidy-up: once the scene is clear, objects skipped for not progressing get one more
                            # round with fresh limits and the detector as it is then (skipped again: final)
  lplus_file: runs/lplus.npy # learned L+ (6x2, .npy), learned once and reused
  swap_file: runs/swap_place.json # `clickbot swap place` writes here; the runner watches it
  oracle_min_visible: 0.3   # 0-1: the sim oracle boxes objects at least this visible
  oracle_boxes_placed: false # true: the sim oracle boxes objects already placed too; false: it leaves them
                            # unboxed, and the fit takes them for unknown there, not for background
  sim_mode: realtime        # lockstep | realtime | stepped: mode of the simulator a mission starts (realtime, like
                            # the robot; stepped: time moves only when the mission is done reacting, so a run
                            # does not depend on the machine's load - `bench missions --stepped`)
  fit_recipe: full          # detector recipe per TFOD update: full (detector section) | fast (CI-sized missions)
  pause_camera_to_fit: true # the hand-camera stream stops while the detector fits (a simulator renders nothing meanwhile)
  sim_keep_targets: 0       # sim only: keep this many task objects, move the rest away (0 = all)
  sim_keep_labels: []       # sim only: keep just these task objects, e.g. [domino]
  detector: learned         # learned (TFOD) | oracle (sim ground-truth boxes: benchmark ablation of detection)

run_log:                    # the mission's MCAP run log (owned by app/config.py; app/run_log.py)
  enabled: true             # every mission writes a log beside its report (--no-log: off)
  folder: runs              # a mission without a report logs to <folder>/<kind>-<scene>-<seed>-<time>/mission.mcap
  jpeg_quality: 90          # 1-100: camera frames are logged as JPEG of this quality (replay detects on them)
  queue_size: 2000          # records waiting for the background writer; beyond, dropped and counted
  chunk_kib: 512            # KiB per MCAP chunk: a crash or kill -9 loses at most the chunk being filled

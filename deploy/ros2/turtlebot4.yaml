# TurtleBot 4 (iRobot Create 3 base, OAK-D camera) on ROS 2 Jazzy with rmw_zenoh.
# The camera is fixed (no pan/tilt head): qnav's camera commands are not sent anywhere.
# Topic names are the TurtleBot 4's defaults; with a namespace (e.g. /robot1) set `namespace`.
name: TurtleBot 4 (Create 3, OAK-D)
domain_id: 0
namespace: ""
node_name: qnav_bridge
base_frame: base_link
odom_frame: odom
odom:
  topic: odom                 # the Create 3's wheel odometry
  spreads: model              # the Create 3 publishes no odometry covariance
  k_sigma: 3.5
  sd_floor: 0.001
  sd_per_metre: 0.02
  sd_per_radian: 0.01
  yaw_sd_per_radian: 0.04
  yaw_sd_per_metre: 0.01
camera:
  topic: oakd/rgb/preview/image_raw     # 250x250 rgb8 preview; the full frames are too large for qnav
  type: sensor_msgs/msg/Image
  info_topic: oakd/rgb/preview/camera_info
  hfov_deg: 69.0
  frame_id: oakd_rgb_camera_optical_frame
  max_rate_hz: 10
head: null
bumpers:
  type: irobot_create_msgs/msg/HazardDetectionVector
  topic: hazard_detection
  zones:                      # the Create 3's bump frames, on its 0.17 m radius (REP 103: x forward, y left)
    bump_front_center: {side: front, x: 0.17, y: 0.0}
    bump_front_left: {side: front, x: 0.147, y: 0.085}
    bump_front_right: {side: front, x: 0.147, y: -0.085}
    bump_left: {side: front, x: 0.06, y: 0.16}
    bump_right: {side: front, x: 0.06, y: -0.16}
cmd_vel:
  topic: cmd_vel
  type: geometry_msgs/msg/Twist   # TwistStamped where the base takes it (set type)
  max_v: 0.3                  # the Create 3 tops out at 0.306 m/s
  max_w: 1.9
  deadman_s: 0.3
clock_topic: /clock
sensor_qos_best_effort: true

# A generic ROS 2 differential base with a pan/tilt camera unit (a Pioneer-like robot, as in the paper):
# wheel odometry with covariance, a mono camera, one std_msgs/Bool per bumper, a ros2_control
# joint trajectory controller for the head.  `qnav sim --ros2` is this robot.
name: generic ROS 2 base with a pan/tilt unit
domain_id: 0
namespace: ""
node_name: qnav_bridge
base_frame: base_link
odom_frame: odom
odom:
  topic: odom
  spreads: covariance         # from the twist covariance (k_sigma standard deviations)
  k_sigma: 3.5
camera:
  topic: camera/image_raw
  type: sensor_msgs/msg/Image
  info_topic: camera/camera_info
  hfov_deg: 45.0
  frame_id: camera_optical_frame
  max_rate_hz: 10
head:
  joint_states: joint_states
  pan_joint: pan_joint
  tilt_joint: tilt_joint
  command_topic: head_controller/joint_trajectory
  command_type: trajectory_msgs/msg/JointTrajectory
  pan_limit_deg: 150.0
  tilt_limit_deg: 90.0
  move_time_s: 0.0
bumpers:
  type: std_msgs/msg/Bool
  zones:                      # one topic per bumper segment: where it touches on the 0.5 m square base
    bumper/front_left: {side: front, x: 0.25, y: 0.15}
    bumper/front_center: {side: front, x: 0.25, y: 0.0}
    bumper/front_right: {side: front, x: 0.25, y: -0.15}
    bumper/rear_left: {side: rear, x: -0.25, y: 0.15}
    bumper/rear_right: {side: rear, x: -0.25, y: -0.15}
cmd_vel:
  topic: cmd_vel
  type: geometry_msgs/msg/Twist
  max_v: 1.0
  max_w: 3.0
  deadman_s: 0.3
clock_topic: /clock
sensor_qos_best_effort: true

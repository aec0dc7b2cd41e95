# The pulley experiment in real time with the control chain in one container:
# the estimator, the kinematic and velocity controllers, the allocator and
# the servo router run in one process and one thread, so a pose reaches the
# thrusters in one hop over the bus (ROS 2 users know this as composition).
# The plant, the motion capture and the sequencer stay processes of their own,
# as the hardware bridges that replace them would be.
#   uvms launch missions/pulley_realtime_composed.yaml
mission: pulley_realtime_composed
global:
  community: pulley
  port: 7447
  clock: realtime
  seed: 0
processes:
  - app: plant
    config: {servo_delay: 0.4, vary: true}
  - app: pose_source
  - app: estimator
    container: control
  - app: kinematic_controller
    container: control
    config: {scheme: FMKC}
  - app: velocity_controller
    container: control
  - app: thruster_allocator
    container: control
  - app: servo_router
    container: control
  - app: mission_sequencer

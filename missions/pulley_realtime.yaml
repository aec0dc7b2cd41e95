# The pulley experiment in real time: every process runs on the wall clock and
# the control loop at 50 Hz, driven by the motion capture, as on the real
# vehicle.  This is the mission to start from when a process is swapped for a
# hardware bridge (the rest stays as it is).  On the basin, add
#   "await LOAD_ATTACHED=1"
# before "phase load" in the sequencer's script so an operator confirms the load.
#   uvms launch missions/pulley_realtime.yaml
mission: pulley_realtime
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
  - app: kinematic_controller
    config: {scheme: FMKC}
  - app: velocity_controller
  - app: thruster_allocator
  - app: servo_router
  - app: mission_sequencer

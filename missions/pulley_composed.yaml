# The pulley experiment in lockstep, with the apps in two containers: the
# simulated world (plant and motion capture) and the control chain.  A
# container runs its apps in one process and one thread, in this order, and
# an app's mail to the next one stays inside the process, so a step crosses
# the bus twice instead of once per app.  Every app keeps its name, status and
# variables on the bus; the results equal those of missions/pulley.yaml.
#   uvms launch missions/pulley_composed.yaml
#   uvms launch missions/pulley_composed.yaml --set kinematic_controller.scheme=DKC
mission: pulley_composed
global:
  community: pulley
  port: 7447
  clock: lockstep
  lockstep_dt: 0.02
  seed: 0
processes:
  - app: plant
    container: world
    config: {servo_delay: 0.4, vary: true}
  - app: pose_source
    container: world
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
    container: control

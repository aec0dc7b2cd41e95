# The pulley experiment in lockstep, with the apps in two containers: the
# simulated world (plant and motion capture) and the control chain.  A
# container runs its apps in one process and one thread, in this order, and
# an app's mail to the next one stays inside the process, so a step crosses
# the bus twice instead of once per app.  Every app keeps its name, status and
# variables on the bus; the results equal those of missions/pulley.yaml.
# A step runs world, db (the hop) and control one after the other, never side
# by side, so they share CPU 0 (warm caches, no wake-up across CPUs) and the
# logger, which records in parallel, has CPU 1 (needs 2 CPUs; drop the cpus
# keys to let the OS place them).
#   uvms launch missions/pulley_composed.yaml
#   uvms launch missions/pulley_composed.yaml --set kinematic_controller.scheme=DKC
mission: pulley_composed
global:
  community: pulley
  port: 7447
  clock: lockstep
  lockstep_dt: 0.02
  seed: 0
  db_cpus: [0]
  logger_cpus: [1]
processes:
  - app: plant
    container: world
    cpus: [0]
    config: {servo_delay: 0.4, vary: true}
  - app: pose_source
    container: world
  - app: estimator
    container: control
    cpus: [0]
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

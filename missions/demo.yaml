# A small demo of the bus core: a counter feeds a relay through a rename,
# a timer ends the mission after 3 s.  `make run` launches it.
mission: demo
global:
  community: demo
  port: 7447
  clock: realtime
processes:
  - app: counter
    config: {app_tick: 5.0, start: 0.0, step: 1.0}
  - app: relay
    remap: {IN: COUNT, OUT: COUNT_X2}
    respawn: true
    config: {gain: 2.0}
  - app: timer
    config: {duration: 3.0}

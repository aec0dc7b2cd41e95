"""Every app ``uvms app NAME`` can run, by name.

Apps are imported lazily, so validating a mission does not load the
numerical stack of apps it does not use.
"""

from __future__ import annotations

import importlib

from uvms_common.errors import ConfigError

#: app name -> "module:Class"
APPS: dict[str, str] = {
    "db": "apps.db.app:Db",
    "logger": "apps.logger.app:Logger",
    "counter": "apps.demo.app:Counter",
    "relay": "apps.demo.app:Relay",
    "timer": "apps.demo.app:Timer",
    "watch": "apps.demo.app:Watch",
    "plant": "sim.plant_app:Plant",
    "pose_source": "apps.pose_source.app:PoseSourceApp",
    "estimator": "apps.estimator.app:Estimator",
    "kinematic_controller": "apps.kinematic_controller.app:KinematicControllerApp",
    "velocity_controller": "apps.velocity_controller.app:VelocityController",
    "thruster_allocator": "apps.thruster_allocator.app:ThrusterAllocator",
    "servo_router": "apps.servo_router.app:ServoRouter",
    "mission_sequencer": "apps.mission_sequencer.app:MissionSequencer",
}


def app_class(name: str, *, file: str | None = None, line: int | None = None,
              key: str | None = None):
    """The App subclass registered as ``name``.

    Raises
    ------
    ConfigError
        ``name`` is not a registered app.
    """
    target = APPS.get(name)
    if target is None:
        raise ConfigError(f"unknown app {name!r}; known apps: {', '.join(sorted(APPS))}",
                          file=file, line=line, key=key)
    module, cls = target.split(":")
    return getattr(importlib.import_module(module), cls)

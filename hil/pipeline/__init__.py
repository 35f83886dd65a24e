"""From the field to decoded topics (composition; docs/pipeline.md).

- :mod:`hil.pipeline.field`: the field simulator (``hil simulate``): a world file's robot
  recorded at sensor level through the real devices, drivers and recorder;
- :mod:`hil.pipeline.stages`: the replay stages, a field log -> odometry, PTZ state and
  landmark observations through the unchanged drivers on the MCAP replay backends and
  perception (``hil perceive``);
- :mod:`hil.pipeline.truth`: the ``/groundtruth/*`` topics;
- :mod:`hil.pipeline.tum`: TUM trajectory export (``hil export tum``).
"""

"""The field simulator's built-in world files (``room.toml``, ``yard.toml``): package data,
read by :func:`hil_mocks.sim.field_world.builtin_world`."""

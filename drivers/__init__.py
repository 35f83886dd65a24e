"""Device drivers: codec + transport + lifecycle, one subpackage per device.

- :mod:`drivers.transport`: ``open_can``, ``open_serial``, the ``Tap`` protocol;
- :mod:`drivers.clock`: ``Clock``, ``SystemClock``, ``ManualClock``;
- :mod:`drivers.encoders`: wheel-encoder board codec (``encoder_board.dbc``), user-DBC mapping,
  differential-drive odometry, ``EncoderDriver``;
- :mod:`drivers.rangefinder`: MaxBotix-style serial codec, framer, ``RangefinderDriver``;
- :mod:`drivers.canlog`: candump ``-L`` reader; :mod:`drivers.checksums`; :mod:`drivers.errors`.

See docs/drivers.md. drivers imports only python-can, pyserial, cantools, numpy (and cv2).
"""

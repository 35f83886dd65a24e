"""pyserial URL handlers of the project (``serial.protocol_handler_packages`` entry).

Registered once by :func:`hil_mocks.install_serial_handlers`; each module is
``protocol_<scheme>.py`` with a ``Serial`` class, as pyserial expects.
"""

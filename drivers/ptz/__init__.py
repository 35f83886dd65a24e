"""PTZ camera heads over serial (Pelco-D, VISCA) and UDP (VISCA over IP).

Layers, each pure and testable without I/O:

- codecs: :mod:`.pelco`, :mod:`.visca`, :mod:`.visca_ip` (frozen dataclasses, encode/decode,
  stream framers);
- command state machines: :mod:`.visca_session`, :mod:`.pelco_session` (sans-IO: ``submit``,
  ``feed``, ``poll`` with the time passed in);
- model profiles (:mod:`.profiles`, data files in ``profiles/``) and the pointing history
  (:mod:`.history`);

and around them the I/O: :mod:`.udp` (VISCA over IP's socket, tapped like a serial port) and
:mod:`.driver` (:class:`~drivers.ptz.driver.PtzDriver`: one interface over the three
transports, on :class:`~drivers.lifecycle.ReopeningDriver`).

See docs/ptz.md.
"""

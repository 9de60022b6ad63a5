"""Kinova Kortex: the adapter (drivers ``kortex``, ``kortex-fake``), its transport seam, and the fake.

* :mod:`drivers.kortex.transport` - :class:`~drivers.kortex.transport.KortexApi`, the part of
  ``kortex_api`` the adapter uses, and the loader of the real package;
* :mod:`drivers.kortex.adapter` - the driver over any ``KortexApi`` (entry point ``kortex``);
* :mod:`drivers.kortex.fake` - a ``KortexApi`` with the real API's semantics and a simulated arm
  behind it (entry point ``kortex-fake``): its client stubs; the messages, enums and exceptions are
  :mod:`drivers.kortex.fake_messages`, the arm and its network :mod:`drivers.kortex.fake_arm`
  (``drivers.kortex.fake`` re-exports both).

Import direction: adapter -> transport; fake_messages -> transport; fake_arm -> fake_messages;
fake -> fake_arm, fake_messages, transport (+ adapter for its entry point).
The package imports nothing at load time; the two entry points are re-exported lazily.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    """``drivers.kortex.make_kortex`` / ``make_kortex_fake``, loaded on first use (PEP 562)."""
    if name == "make_kortex":
        from drivers.kortex.adapter import make_kortex

        return make_kortex
    if name == "make_kortex_fake":
        from drivers.kortex.fake import make_kortex_fake

        return make_kortex_fake
    raise AttributeError(f"module 'drivers.kortex' has no attribute {name!r}")

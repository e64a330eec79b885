"""The onboard controller of the snake robot.

The core (``slam``, ``planning``, ``control``, ``navigator``, ``datatypes``) is pure and
synchronous: it takes inputs and the current time as arguments. The shell (``drivers``,
``uplink``, ``service``, ``cli``) does the I/O on the asyncio event loop.
"""

import logging as _logging

# A library's loggers get a NullHandler (logging HOWTO): the programs configure the output
# (snake-onboard run: onboard.journal); a host of the library that does not stays quiet.
_logging.getLogger("onboard").addHandler(_logging.NullHandler())

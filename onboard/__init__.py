"""The onboard controller of the snake robot.

The core (``slam``, ``planning``, ``control``, ``navigator``, ``datatypes``) is pure and
synchronous: it takes inputs and the current time as arguments. The shell (``drivers``,
``uplink``, ``service``, ``cli``) does the I/O on the asyncio event loop.
"""

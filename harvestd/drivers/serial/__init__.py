"""The serial backend: the two boards over ``docs/protocol.md``, through pyserial-asyncio-fast.

``link`` is one port (framing, handshake, retries, reconnects), ``boards`` the devices on top
of the links, ``backend`` the robot brought up from the YAML.
"""

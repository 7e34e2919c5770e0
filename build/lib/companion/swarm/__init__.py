"""Swarm mode: one companion per aircraft sharing vehicle state over MQTT (docs/swarm.md).

``codec`` (payloads, topics, validation) and ``neighbours`` (the neighbour table, the brake
decision) are sans-IO and take time as an argument; ``client`` moves the bytes with aiomqtt.
"""

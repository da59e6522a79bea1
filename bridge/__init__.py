"""The links between the two PCs and nothing else: video over zenoh, steering over CAN.

Adapters translate; they never decide.
"""

"""System-PC: perception (road marks, ACSD), situations (kNN), reward, the RL agent.

It sees the road only through frames from a `bridge` frame source and steers only through CAN,
so the same code runs against a real framegrabber and a real CAN bus (paper §3-§6).
"""

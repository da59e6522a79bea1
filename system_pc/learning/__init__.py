"""The System-PC's learning (paper §3 and §5): the situation database with its kNN match, the
reward, the agent and its update rules, Smoothness, the knowledge base and the delayed-reward
chain."""

"""Simulation: the teaching contract (answers, step context, learner view), the one session
engine, sessions, the guard around plugin calls and the random streams."""

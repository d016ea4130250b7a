"""Truths and simulators: hidden effects, concealed-physics scenarios, estimate and recording
simulators, and the demos that run a service against them on loopback.

May import: every package below (site, monitor, diagnosis, identify, engine) — nothing imports it
but the commands.
"""

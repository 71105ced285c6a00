"""Checks of the exercises over :mod:`dpgcore.rl` (notebooks 06, 07, 12 and 13's 13.4), one module per library module.

``agent`` (6.1-6.3, 7.1-7.4; the whole update, 6.4 and 7.5, in ``agent_update``), ``nstep`` (12.1), ``per`` (12.2)
and ``pixel_envs`` (13.4).
"""

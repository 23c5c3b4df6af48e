"""The scripted expert that generates demonstrations (extra ``[sim]``): scene geometry, motion primitives, a pure
planner over the task's goal predicates, one module per skill, human pacing, and ``tempovla generate``.

Layer: imports ``retime``, ``data`` and ``sim``; nothing below imports it except ``eval`` and the CLI.
"""

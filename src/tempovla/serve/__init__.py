"""Deployment: ``tempovla serve`` (a policy server) and a light robot-side client.

``tempovla.serve.client`` and ``tempovla.serve.protocol`` import numpy, msgpack and websockets only, so the robot
computer never loads torch or a simulator; ``tempovla.serve.server`` loads the model lazily. Nothing is imported here,
so ``import tempovla.serve.client`` stays light.
"""

"""Deployment: ``tempovla serve`` (a policy server) and a light robot-side client.

The client and the wire format live in ``tempovla_client`` (``clients/python``, also its own distribution
``tempovla-client``: numpy, msgpack and websockets, no tempovla); ``tempovla.serve.client`` and
``tempovla.serve.protocol`` re-export them. ``tempovla.serve.server`` loads the model lazily. Nothing is imported
here, so ``import tempovla.serve.client`` stays light.
"""

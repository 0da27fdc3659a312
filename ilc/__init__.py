"""The controller: low-level LP optimizer, high-level learning laws, inner pressure loop.

Nothing in this package may import the simulator: it sees the bench only through
:mod:`plant.interface`.
"""

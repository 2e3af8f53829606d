"""The carried object moving along the swarm's tree (issue 28): motion.py (a leg of motion and the
poses along it), guidance.py (what the robot nearest the object tells it, as a leg in the world's
frame, per cost model), stepper.py (one round of the transport, sans-IO)."""

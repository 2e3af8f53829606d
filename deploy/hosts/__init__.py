"""Deploying across hosts: the inventory, certificates, access control and `swarmpath host`."""

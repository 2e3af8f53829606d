"""The live web view of a swarm (`swarmpath view`): an aiohttp server and a page drawn on a canvas."""

"""What agents and observers say to each other besides the state message: Zenoh keys, payloads,
reports and report batches (docs/protocol.md)."""

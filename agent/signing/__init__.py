"""Signed mode (docs/security.md): the signing material, the signed formats, the verifier, the signers
of robots alone and those of a packed process's batches."""

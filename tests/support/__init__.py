"""Test helpers: a scripted vehicle, hostile input, shared end-to-end plumbing (not part of the runtime)."""

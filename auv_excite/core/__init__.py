"""The numerical core's plumbing: errors, the one decoding boundary for documents, file
writing, seeds and random generators, and JAX's configuration."""

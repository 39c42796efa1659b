"""Certificates for a run across machines (`make certs`)."""

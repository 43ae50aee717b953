"""Deployment security: certificates for mutual TLS between hosts, and the per-host Zenoh configs that use them."""

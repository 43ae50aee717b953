"""Wire contract: immutable messages with strict msgpack encode/decode."""

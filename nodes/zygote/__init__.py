"""The fork server a launcher starts first, so that its nodes start from one warm, compiled image."""

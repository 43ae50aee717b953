"""The remote monitor: a read-only Zenoh view of a fleet, its MCAP recording and plots."""

"""swarmcli package."""

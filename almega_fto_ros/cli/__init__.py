"""Command-line entry points: simulate, bringup, report; and plotting."""

"""The bridge to Home Assistant: its WebSocket and REST client, and a local instance to run."""

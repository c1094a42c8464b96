"""What tests share: plain helpers, imported by tests and conftest files (never a test)."""

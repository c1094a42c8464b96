"""The tokens of the in-process service's tests, and the header that carries one."""

TOKEN = "s3cret-token"
"""The write token."""
READ_TOKEN = "r3ad-only"


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}

"""The house a served dashboard shows, and who may read it."""

READ_TOKEN = "reader-t0ken"
HOUSE = "h1"
STEPPED = 8  # samples sent one by one at the end: one control step each

"""The source of the built-in subjects."""

PAPER = "Tran et al., tidal lung simulation for the IST, Table 1"

"""The reproduction report: every figure of the paper from our runs, the claims table, the
animations, in one HTML page (``biosteer reproduce``)."""

"""Onboard 500 Hz loop: angular-velocity control (eq. 68), Lee's moment law (eq. 10-11) and control allocation (eq. 69-79)."""

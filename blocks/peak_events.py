"""The bits of the peak detector's ``events`` output: one integer tells a recorder whether anything
happened this scan (shared by :mod:`blocks.peak_detector` and its batch, :mod:`blocks.peak_batch`)."""

EV_SP_CHANGE, EV_ONSETS, EV_FIRST_PEAK, EV_SECOND_PEAK, EV_DONE, EV_DIVERGING = 1, 2, 4, 8, 16, 32

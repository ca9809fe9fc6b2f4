"""``dmrac preflight``: what a flight depends on, checked before anything is armed.

``checks`` holds the verdicts (pure functions over what was read), ``observe`` the reading
(the autopilot over the link, the control step on this computer, the record's disk),
``cli`` the command line and its report.
"""

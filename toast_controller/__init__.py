"""The TOAST controller: SMPPI feed-forward MPC plus optimal LQR tracking feedback on one model."""

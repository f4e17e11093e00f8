"""The daemon: watch an inbox folder, plan (and upload) every mask dropped there, tell systemd how it goes."""

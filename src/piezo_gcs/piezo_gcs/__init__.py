"""The hardware side of the stage: a client of PI's General Command Set (GCS 2.0) over TCP,
an emulator of such a digital piezo controller around the project's stage model, and the
``gcs_bridge`` node that gives a controller the stage node's contract."""

"""`python -m services.learner --config runs/<id>/config.json`."""

from services.learner.service import LearnerService

if __name__ == "__main__":
    raise SystemExit(LearnerService().run())

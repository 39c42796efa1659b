"""`python -m services.learner --config runs/<id>/config.json`."""

import sys

from common.config import ConfigError
from services.learner.service import LearnerService

if __name__ == "__main__":
    try:
        service = LearnerService()
    except ConfigError as exc:  # found only once the learner is built (sac.update=compiled)
        print(f"config error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    raise SystemExit(service.run())

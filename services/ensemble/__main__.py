"""`python -m services.ensemble --config runs/<id>/config.json`."""

from services.ensemble.service import EnsembleService

if __name__ == "__main__":
    EnsembleService().run()

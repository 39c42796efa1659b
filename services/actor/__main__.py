"""`python -m services.actor --config runs/<id>/config.json --instance 0 [--role eval]`."""

from services.actor.service import ActorService

if __name__ == "__main__":
    ActorService().run()

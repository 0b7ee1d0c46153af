from replay.cli import app

if __name__ == "__main__":  # worker processes of `replay batch` import this module again
    app(prog_name="replay")

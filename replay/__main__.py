from replay.cli import app

app(prog_name="replay")

from askloop.backend.cli import main

main()

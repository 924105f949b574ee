from damagemap.cli import main

main()

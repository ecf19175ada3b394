from hairtool.cli import main

main()

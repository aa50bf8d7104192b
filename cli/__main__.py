from rcp_maniskill.cli.main import main

main()

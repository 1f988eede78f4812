"""The nxtway application: command line, scenarios and the SIL runner."""

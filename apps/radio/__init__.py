"""The radio bridge's parts (apps/radio_bridge.py): its links to the board."""

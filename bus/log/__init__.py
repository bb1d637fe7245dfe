"""Logs: an MCAP writer and reader that know no message encoding, and the 3-D scene.

``bus.log.writer`` writes channels, metadata and attachments in strict
log-time order; ``bus.log.reader`` reads them back, from a whole file or
from what a killed run left; ``bus.log.scene`` derives Foxglove's 3-D
messages from the ground truth and the coordinator's debug channel.
"""

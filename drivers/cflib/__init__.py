"""The Crazyflie driver over cflib (`radio://`, `udp://`, `usb://`, `mock://`): the only package that
imports cflib. The link, the link process that runs cflib in a child, mailboxes, keepalive.
"""

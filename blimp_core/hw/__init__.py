"""The hardware codecs and drivers: NatNet (natnet, natnet_client), the radio frames and the XBee
(radio, xbee_link, serial_link), the board's firmware core (board), the ultrasonic range finder.
On the base only: they speak bytes, not the bus."""

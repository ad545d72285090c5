"""Tests of transport: the Zenoh link, MQTT, the secured link."""

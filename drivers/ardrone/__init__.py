"""Parrot AR.Drone 2.0 over its Wi-Fi protocol: the codec (`codec`), the pure session
(`session`), the asyncio driver (`driver`, URI `ardrone://HOST`) and an emulator
(`emulator`, `server`)."""

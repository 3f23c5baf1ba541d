"""perchlink.aero"""

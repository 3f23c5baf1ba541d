"""perchlink.recording"""

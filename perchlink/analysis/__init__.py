"""perchlink.analysis"""

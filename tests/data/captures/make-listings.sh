#!/bin/sh
# Regenerates the derived captures and the per-frame tshark listings next to each capture.
# Needs Debian's tshark (apt-get install tshark); the tests only read the committed files.
set -eu
cd "$(dirname "$0")"

# The same real frames in the other container formats the agent reads.
editcap -F pcapng tcpdump_ieee802.11_exthdr.pcap tcpdump_ieee802.11_exthdr.pcapng
editcap -F nsecpcap tcpdump_ieee802.11_exthdr.pcap tcpdump_ieee802.11_exthdr.nsec.pcap
editcap -F nsecpcap tcpdump_ieee802.11_meshid.pcap meshid.tmp.nsec.pcap
editcap -F pcapng meshid.tmp.nsec.pcap tcpdump_ieee802.11_meshid.nsec.pcapng
rm meshid.tmp.nsec.pcap
# Edge-case radiotap headers around a real probe request (see make_crafted.py).
python3 make_crafted.py

for capture in *.pcap *.pcapng; do
    tshark -r "$capture" -T fields -E header=y -E separator=/t \
        -e frame.number -e frame.time_epoch -e wlan.fc.type_subtype \
        -e wlan.sa -e wlan.ta -e radiotap.dbm_antsignal -e radiotap.flags.badfcs -e _ws.malformed \
        > "$capture.tshark.tsv"
done
